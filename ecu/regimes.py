"""Table I weight sets and the adaptive switch between them (paper section IV-C).

A regime is one row of Table I: the slope band it covers, its LQ weights, and the road model
the ECU assumes while it is active.  Below the lowest band (e.g. ice) there is no
compensation: the regime ``NO_COMPENSATION``.  The switch is a pure function of
(previous switch state, slope estimate, time step), with a hysteresis band around every
threshold and a dwell time a new regime must persist for, so that a noisy estimate near a
threshold does not chatter between weight sets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NO_COMPENSATION = "none"
_TIME_ROUND_OFF_S = 1e-9


@dataclass(frozen=True, slots=True)
class Regime:
    name: str
    road_model: str        # road id in roads.toml whose tyre curve the ECU assumes
    min_slope: float       # Table I: switch to this set when d mu / d s >= min_slope
    terminal_weight: np.ndarray   # F, 3x3
    output_weight: np.ndarray     # Q, 3x3
    input_weight: np.ndarray      # R, 1x1


@dataclass(frozen=True, slots=True)
class SwitchState:
    active: str
    candidate: str | None = None
    candidate_for_s: float = 0.0


def classify(slope: float, regimes: tuple[Regime, ...]) -> str:
    """The Table I row whose band holds ``slope`` (regimes sorted by falling ``min_slope``)."""
    for regime in regimes:
        if slope >= regime.min_slope:
            return regime.name
    return NO_COMPENSATION


def _band(name: str, regimes: tuple[Regime, ...]) -> tuple[float, float]:
    upper = math.inf
    for regime in regimes:
        if regime.name == name:
            return regime.min_slope, upper
        upper = regime.min_slope
    return -math.inf, upper  # NO_COMPENSATION


def next_regime(state: SwitchState, slope: float, dt_s: float, regimes: tuple[Regime, ...],
                hysteresis: float, dwell_s: float) -> SwitchState:
    """Advance the switch by one period.

    The active regime is kept while ``slope`` stays inside its band widened on both sides
    by ``hysteresis`` times the threshold (relative: the bands of Table I differ tenfold); otherwise the regime the slope falls in becomes the
    candidate, and it takes over once it has been the candidate for ``dwell_s``.
    """
    low, high = _band(state.active, regimes)
    if low * (1.0 - hysteresis) <= slope < high * (1.0 + hysteresis):
        return SwitchState(active=state.active)
    target = classify(slope, regimes)
    held_for = state.candidate_for_s + dt_s if target == state.candidate else dt_s
    # held_for sums dt_s period by period; allow for the round-off of that sum (ten 0.02 s
    # periods add up to 0.19999999999999998 s), else a dwell of k periods would take k + 1.
    if held_for >= dwell_s - _TIME_ROUND_OFF_S:
        return SwitchState(active=target)
    return SwitchState(active=state.active, candidate=target, candidate_for_s=held_for)
