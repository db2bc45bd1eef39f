"""Receding-horizon linear-quadratic tracking (paper eq. 6-11).

Over an N-step window the cost is
    J = 1/2 e_N' F e_N + 1/2 sum_{k<N} (e_k' Q e_k + du_k' R du_k),   e_k = C dx_k - dr_k,
with A, B held at the current linearization.  Backward from K_N = C'FC, g_N = C'F dr_N:
    S_k    = R + B' K_{k+1} B
    L_FB_k = S_k^-1 B' K_{k+1} A                       (eq. 9)
    L_FF_k = S_k^-1 B'                                 (eq. 9)
    K_k    = A' K_{k+1} (A - B L_FB_k) + C'QC          (eq. 10, in the form without (I + B R^-1 B'K)^-1)
    g_k    = (A - B L_FB_k)' g_{k+1} + C'Q dr_k        (eq. 9, by the push-through identity)
and the first move du_0 = -L_FB_0 dx_0 + L_FF_0 g_1 is applied (receding horizon).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve

from ecu.weights import weight_problem


@dataclass(frozen=True, slots=True)
class FirstMove:
    """Gains of the first step of the window: du_0 = -feedback @ dx_0 + feedforward_nm."""

    feedback: np.ndarray          # L_FB_0, shape (m, n)
    feedforward_nm: np.ndarray    # L_FF_0 g_1, shape (m,): zero when the reference is zero (eq. 8)
    cost_to_go: np.ndarray        # K_0, shape (n, n)


def check_weights(c: np.ndarray, q: np.ndarray, r: np.ndarray, f: np.ndarray) -> None:
    """Shapes and definiteness: Q, F symmetric positive semidefinite, R symmetric positive
    definite (``ecu.weights.weight_problem``); ``ValueError`` naming the weight otherwise."""
    n_out = c.shape[0]
    for name, w, size, definite in (("Q", q, n_out, False), ("F", f, n_out, False), ("R", r, r.shape[0], True)):
        if w.shape != (size, size):
            raise ValueError(f"{name} must be {size}x{size}, got {w.shape}")
        problem = weight_problem(w, definite=definite)
        if problem:
            raise ValueError(f"{name} {problem}")


def first_move(
    a: np.ndarray,
    b: np.ndarray,
    c: np.ndarray,
    q: np.ndarray,
    r: np.ndarray,
    f: np.ndarray,
    n_steps: int,
    reference: np.ndarray | None = None,
) -> FirstMove:
    """Solve the N-step LQ tracking problem backwards and return the first move's gains.

    ``reference`` is dr_0..dr_N, shape (n_steps + 1, n_out); ``None`` means dr = 0 (eq. 8),
    and then the feedforward term vanishes.
    """
    if n_steps < 1:
        raise ValueError(f"horizon must be at least 1 step, got {n_steps}")
    ctq = c.T @ q
    ctqc = ctq @ c
    k = c.T @ f @ c
    g = None if reference is None else c.T @ f @ reference[n_steps]
    single_input = b.shape[1] == 1  # S is 1x1: divide instead of calling a solver 2N times
    for step in range(n_steps - 1, -1, -1):
        btk = b.T @ k
        s = r + btk @ b
        l_fb = btk @ a / s[0, 0] if single_input else solve(s, btk @ a, assume_a="pos")
        if step == 0:
            feedforward = np.zeros(b.shape[1]) if g is None else solve(s, b.T @ g, assume_a="pos")
        closed = a - b @ l_fb
        k = a.T @ k @ closed + ctqc
        k = 0.5 * (k + k.T)  # keep K symmetric against round-off
        if g is not None:
            g = closed.T @ g + ctq @ reference[step]
    return FirstMove(feedback=l_fb, feedforward_nm=feedforward, cost_to_go=k)
