"""Receding-horizon LQ tracking (eq. 6-11): the DARE limit, a batch least-squares solution of
the same problem, the paper's form of the Riccati step, and scalar closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from ecu.rhlqt import check_weights, first_move

ROADS = ["dry", "wet", "cobble"]


def _dare_gain(ad, bd, q_state, r) -> tuple[np.ndarray, np.ndarray]:
    p = solve_discrete_are(ad, bd, q_state, r)
    return np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad), p


def _weights(m):
    reg = m.regime
    return reg.output_weight, reg.input_weight, reg.terminal_weight


@pytest.mark.parametrize("road_id", ROADS)
def test_first_gain_converges_to_the_infinite_horizon_gain(road_id, paper_model):
    m = paper_model(road_id)
    q, r, f = _weights(m)
    l_inf, p_inf = _dare_gain(m.ad, m.bd, m.c.T @ q @ m.c, r)
    move = first_move(m.ad, m.bd, m.c, q, r, f, 2000)
    rel = np.linalg.norm(move.feedback - l_inf) / np.linalg.norm(l_inf)
    assert rel < 1e-6
    assert np.linalg.norm(move.cost_to_go - p_inf) / np.linalg.norm(p_inf) < 1e-6
    # the limit gain stabilizes the model (test_dare of python-control)
    assert np.abs(np.linalg.eigvals(m.ad - m.bd @ move.feedback)).max() < 1.0


@pytest.mark.parametrize("road_id", ROADS)
def test_gain_error_decreases_with_the_horizon(road_id, paper_model):
    """Not strictly monotone at short horizons (the terminal weight F is not the DARE
    solution), but over a doubling sequence of N the error falls every time, down to the
    round-off floor (~1e-14)."""
    m = paper_model(road_id)
    q, r, f = _weights(m)
    l_inf, _ = _dare_gain(m.ad, m.bd, m.c.T @ q @ m.c, r)
    errors = [np.linalg.norm(first_move(m.ad, m.bd, m.c, q, r, f, n).feedback - l_inf)
              / np.linalg.norm(l_inf) for n in (10, 20, 40, 80, 160, 320)]
    assert all(later < earlier or later < 1e-12 for earlier, later in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-4


def _batch_first_move(ad, bd, c, q, r, f, n, dx0, reference) -> float:
    """Minimize the N-step cost directly: stack x_k = A^k x0 + sum_j A^(k-1-j) B u_j and solve
    the weighted least-squares problem in u_0..u_{N-1}."""
    nx, nu = bd.shape
    powers = [np.eye(nx)]
    for _ in range(n):
        powers.append(ad @ powers[-1])
    rows, targets = [], []
    for k in range(1, n + 1):                         # e_0 does not depend on u
        weight = np.linalg.cholesky(f if k == n else q).T   # e' W e = |chol' e|^2
        g = np.zeros((nx, n * nu))
        for j in range(k):
            g[:, j * nu:(j + 1) * nu] = powers[k - 1 - j] @ bd
        rows.append(weight @ c @ g)
        targets.append(weight @ (reference[k] - c @ powers[k] @ dx0))
    r_chol = np.linalg.cholesky(r).T
    for j in range(n):
        row = np.zeros((nu, n * nu))
        row[:, j * nu:(j + 1) * nu] = r_chol
        rows.append(row)
        targets.append(np.zeros(nu))
    u, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(targets), rcond=None)
    return float(u[0])


@pytest.mark.parametrize("n_steps", [1, 5, 8, 10])
@pytest.mark.parametrize("road_id", ROADS)
def test_first_move_equals_the_batch_least_squares_solution(road_id, n_steps, paper_model):
    m = paper_model(road_id)
    q, r, f = _weights(m)
    rng = np.random.default_rng(42 + n_steps)
    dx0 = rng.normal(size=4) * np.array([3.0, 0.3, 2e-3, 0.05])
    reference = rng.normal(size=(n_steps + 1, 3)) * np.array([0.2, 0.2, 0.05])
    move = first_move(m.ad, m.bd, m.c, q, r, f, n_steps, reference=reference)
    du0 = float(-(move.feedback @ dx0)[0] + move.feedforward_nm[0])
    expected = _batch_first_move(m.ad, m.bd, m.c, q, r, f, n_steps, dx0, reference)
    assert du0 == pytest.approx(expected, rel=1e-8, abs=1e-8 * abs(expected))
    # the feedforward is what the reference contributes: it vanishes with dr = 0 (eq. 8)
    assert float(move.feedforward_nm[0]) == pytest.approx(
        _batch_first_move(m.ad, m.bd, m.c, q, r, f, n_steps, np.zeros(4), reference), rel=1e-8)
    assert first_move(m.ad, m.bd, m.c, q, r, f, n_steps).feedforward_nm[0] == 0.0


def test_cost_to_go_follows_the_papers_form_of_the_riccati_step(paper_model):
    """Eq. 10 as printed, K_k = A' K (I + B R^-1 B' K)^-1 A + C'QC, against the implementation's
    K_k = A' K (A - B L) + C'QC: two forms of one recursion."""
    m = paper_model("dry")
    q, r, f = _weights(m)
    a, b, c = m.ad, m.bd, m.c
    k = c.T @ f @ c
    for n in range(1, 13):
        k = a.T @ k @ np.linalg.solve(np.eye(4) + b @ np.linalg.solve(r, b.T) @ k, a) + c.T @ q @ c
        got = first_move(a, b, c, q, r, f, n).cost_to_go
        assert np.abs(got - k).max() < 1e-9 * np.abs(k).max()


def test_scalar_integrator_closed_form():
    """x+ = x + u, cost q x^2 + r u^2: P = (q + sqrt(q^2 + 4 q r)) / 2, K = P / (r + P)."""
    q, r = 2.0, 3.0
    one = np.ones((1, 1))
    p = 0.5 * (q + math.sqrt(q * q + 4 * q * r))
    move = first_move(one, one, one, q * one, r * one, 0.0 * one, 200)
    assert move.cost_to_go[0, 0] == pytest.approx(p, rel=1e-12)
    assert move.feedback[0, 0] == pytest.approx(p / (r + p), rel=1e-12)


def test_one_step_closed_form():
    """N = 1: L = b K1 a / (r + b^2 K1) with K1 = c f c."""
    a, b, c, q, r, f = 0.9, 0.4, 2.0, 1.5, 0.3, 5.0
    k1 = c * f * c
    move = first_move(np.array([[a]]), np.array([[b]]), np.array([[c]]), np.array([[q]]),
                      np.array([[r]]), np.array([[f]]), 1)
    assert move.feedback[0, 0] == pytest.approx(b * k1 * a / (r + b * b * k1), rel=1e-14)
    assert move.cost_to_go[0, 0] == pytest.approx(a * k1 * (a - b * b * k1 * a / (r + b * b * k1)) + c * q * c,
                                                  rel=1e-14)


def test_zero_dynamics_closed_form(paper_model):
    """A = 0 (python-control mateqn_test): no gain, and the cost to go is C'QC at every N."""
    m = paper_model("dry")
    q, r, f = _weights(m)
    for n in (1, 3, 25):
        move = first_move(np.zeros((4, 4)), m.bd, m.c, q, r, f, n)
        assert np.array_equal(move.feedback, np.zeros((1, 4)))
        assert np.allclose(move.cost_to_go, m.c.T @ q @ m.c, rtol=1e-14, atol=0.0)


def test_horizon_must_be_positive(paper_model):
    m = paper_model("dry")
    q, r, f = _weights(m)
    for n in (0, -3):
        with pytest.raises(ValueError, match="horizon"):
            first_move(m.ad, m.bd, m.c, q, r, f, n)


def test_check_weights_rejects_indefinite_weights(paper_model):
    m = paper_model("dry")
    q, r, f = _weights(m)
    check_weights(m.c, q, r, f)
    with pytest.raises(ValueError, match="R must be positive definite"):
        check_weights(m.c, q, np.zeros((1, 1)), f)
    with pytest.raises(ValueError, match="positive semidefinite"):
        check_weights(m.c, np.diag([1.0, -1.0, 1.0]), r, f)
    with pytest.raises(ValueError, match="symmetric"):
        check_weights(m.c, q + np.triu(np.ones((3, 3)), 1), r, f)
