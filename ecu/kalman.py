"""Kalman state estimator around a moving operating point (paper eq. 12-15).

The paper's one-step predictor (eq. 12, 14, 15)
    dx_{k+1} = A dx_k + B du_k + H_k (dy_k - C dx_k),  H_k = A S_k C' (C S_k C' + V)^-1,
is the same recursion as a measurement update followed by a time update with H = A M;
it is written that way here so that the 20 ms step can use the estimate that already
contains the frame just received.  Two changes from the paper, both from docs/paper-notes.md:
process noise W is added (without it S -> 0 and the filter stops listening), and the
operating point's drift Gamma f(x0, u0) enters the prediction (eq. 13's re-basing on a
moving operating point).  The filter estimates the full state x; dx = x - x0 is formed
by the caller against whatever operating point is current.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve


def measurement_update(
    x_prior: np.ndarray, s_prior: np.ndarray, y: np.ndarray, c: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior estimate and covariance after measuring y = C x + noise(V)."""
    # M = S C' (C S C' + V)^-1, solved by Cholesky rather than an explicit inverse
    innovation_cov = c @ s_prior @ c.T + v
    gain = cho_solve(cho_factor(innovation_cov), c @ s_prior).T
    # x = x + M (y - C x)
    x_post = x_prior + gain @ (y - c @ x_prior)
    # Joseph form S = (I - MC) S (I - MC)' + M V M': stays symmetric positive semidefinite
    i_mc = np.eye(x_prior.size) - gain @ c
    s_post = i_mc @ s_prior @ i_mc.T + gain @ v @ gain.T
    return x_post, s_post


def time_update(
    x_post: np.ndarray,
    s_post: np.ndarray,
    operating_state: np.ndarray,
    ad: np.ndarray,
    bd: np.ndarray,
    gamma: np.ndarray,
    drift: np.ndarray,
    compensation: np.ndarray,
    w: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Prediction over one period with the ZOH model about (x0, u0).

    x_{k+1} = x0 + Ad (x_k - x0) + Bd du_k + Gamma f(x0, u0)
    S_{k+1} = Ad S_k Ad' + W
    """
    x_next = operating_state + ad @ (x_post - operating_state) + bd @ compensation + gamma @ drift
    s_next = ad @ s_post @ ad.T + w
    return x_next, 0.5 * (s_next + s_next.T)
