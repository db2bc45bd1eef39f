"""Recursive least squares of the road's friction slope (paper eq. 17-19).

The paper's regression is y(k) = phi(k) theta + v with y the friction coefficient, phi the
slip ratio and theta = d mu / d s.  Fitted through the origin this estimates the *secant*
mu / s, not the tangent (docs/paper-notes.md); ``ecu.controller`` turns it into a tangent with
the shape of the active road model.  The single-parameter form is kept because it is
always excited while the car drives (phi = slip > 0), whereas a local tangent fit with an
intercept is only excited during tip-ins and winds up in between.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class RlsState:
    slope: float        # theta
    covariance: float   # P


def rls_update(state: RlsState, regressor: float, observation: float, forgetting: float,
               max_covariance: float) -> RlsState:
    """One step of eq. 18 for a scalar parameter.

    L = P phi / (lambda + phi P phi);  theta += L (y - phi theta);  P = (1 - L phi) P / lambda,
    with P held below ``max_covariance`` so that long unexcited stretches do not wind it up.
    """
    p = state.covariance
    gain = p * regressor / (forgetting + regressor * p * regressor)
    slope = state.slope + gain * (observation - regressor * state.slope)
    covariance = min((1.0 - gain * regressor) * p / forgetting, max_covariance)
    return RlsState(slope=slope, covariance=covariance)
