"""Zero-order hold of eq. 5: against scipy, against quadrature, and the drift term it carries."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad_vec, solve_ivp
from scipy.linalg import expm
from scipy.signal import cont2discrete

from ecu.linearize import zero_order_hold

TS = 0.02
ROADS = ["dry", "wet", "cobble"]


def _rel(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(x - ref).max() / np.abs(ref).max())


@pytest.mark.parametrize("road_id", ROADS)
def test_zoh_matches_scipy_cont2discrete(road_id, paper_model):
    m = paper_model(road_id)
    ad, bd, _ = zero_order_hold(m.a, m.b, TS)
    ad_ref, bd_ref, *_ = cont2discrete((m.a, m.b, m.c, np.zeros((3, 1))), TS, method="zoh")
    err = max(_rel(ad, ad_ref), _rel(bd, bd_ref))
    print(f"{road_id}: ZOH vs cont2discrete {err:.1e}")
    assert err < 1e-10


@pytest.mark.parametrize("road_id", ROADS)
def test_gamma_is_the_integral_of_the_state_transition(road_id, paper_model):
    m = paper_model(road_id)
    ad, bd, gamma = zero_order_hold(m.a, m.b, TS)
    assert np.array_equal(bd, gamma @ m.b)
    quadrature, abserr = quad_vec(lambda t: expm(m.a * t), 0.0, TS, epsabs=0.0, epsrel=1e-13)
    assert _rel(gamma, quadrature) < 1e-10
    # and A Gamma = Ad - I (the identity behind eq. 5's A^-1 (expm(A Ts) - I))
    assert _rel(m.a @ gamma, ad - np.eye(4)) < 1e-10


def test_gamma_carries_the_drift_of_the_affine_model(paper_model):
    """x(k+1) - x0 = Ad (x(k) - x0) + Bd du + Gamma f0 is the exact solution of
    x' = f0 + A (x - x0) + B du over one period (du held): the prediction the Kalman filter uses."""
    m = paper_model("wet")
    ad, bd, gamma = zero_order_hold(m.a, m.b, TS)
    rng = np.random.default_rng(7)
    x0 = np.asarray(m.state)
    f0 = np.array([12.0, 0.9, -0.02, 0.8])
    dx = rng.normal(size=4) * np.array([2.0, 0.2, 1e-3, 0.05])
    du = np.array([7.5])
    sol = solve_ivp(lambda t, x: f0 + m.a @ (x - x0) + m.b @ du, (0.0, TS), x0 + dx,
                    method="Radau", rtol=1e-12, atol=1e-14)
    predicted = x0 + ad @ dx + bd @ du + gamma @ f0
    assert np.abs(sol.y[:, -1] - predicted).max() < 1e-8 * np.abs(x0).max()


def test_forward_euler_diverges_where_the_zoh_is_stable(paper_model):
    """docs/plant-spec.md: at 20 ms the stiff slip pole makes forward Euler unstable; the ZOH is not."""
    m = paper_model("dry")
    ad, _, _ = zero_order_hold(m.a, m.b, TS)
    assert np.abs(np.linalg.eigvals(np.eye(4) + TS * m.a)).max() > 1.0
    assert np.abs(np.linalg.eigvals(ad)).max() < 1.0
