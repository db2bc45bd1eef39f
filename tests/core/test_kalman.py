"""Kalman estimator (eq. 12-15 with process noise): on the linear, time-invariant ZOH model of
a paper operating point with known noise, the unmeasured shaft twist is recovered, the
filter's covariance is honest, and its steady state is the one of the dual Riccati equation."""

from __future__ import annotations

import control
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from ecu.kalman import measurement_update, time_update

# What the ECU measures (ecu.controller): engine speed, driven-wheel speed, vehicle speed.
MEASURED = np.array([[1.0, 0.0, 0.0, 0.0],
                     [0.0, 1.0, 0.0, 0.0],
                     [0.0, 0.0, 0.0, 1.0]])
TWIST = 2
N_STEPS = 3000       # noisy runs (60 s of driving)
BURN_IN = 500


def _filter_step(x, s, y, du, m, v, w):
    """Measurement update, then prediction about a zero operating point with zero drift."""
    zeros = np.zeros(4)
    x_post, s_post = measurement_update(x, s, y, MEASURED, v)
    x_next, s_next = time_update(x_post, s_post, zeros, m.ad, m.bd, m.gamma, zeros, du, w)
    return x_post, s_post, x_next, s_next


def _simulate(m, settings, noise: bool, n_steps: int = N_STEPS, seed: int = 3):
    """True system x+ = Ad x + Bd u + w, y = C x + v; the filter starts 10 sigma off in twist."""
    rng = np.random.default_rng(seed)
    v, w = settings.measurement_cov, settings.process_cov
    chol_w, chol_v = np.linalg.cholesky(w), np.linalg.cholesky(v)
    x_true = np.zeros(4)
    s = settings.initial_cov.copy()
    x_hat = np.array([0.0, 0.0, 10.0 * np.sqrt(s[TWIST, TWIST]), 0.0])
    errors, variances = np.empty((n_steps, 4)), np.empty((n_steps, 4))
    for k in range(n_steps):
        y = MEASURED @ x_true + (chol_v @ rng.standard_normal(3) if noise else 0.0)
        du = np.array([20.0 * np.sin(0.05 * k)])      # some excitation, known to the filter
        x_post, s_post, x_hat, s = _filter_step(x_hat, s, y, du, m, v, w)
        errors[k] = x_true - x_post
        variances[k] = np.diag(s_post)
        x_true = m.ad @ x_true + m.bd @ du + (chol_w @ rng.standard_normal(4) if noise else 0.0)
    return errors, variances


@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
def test_twist_estimate_converges_without_noise(road_id, paper_model, settings):
    errors, _ = _simulate(paper_model(road_id), settings, noise=False, n_steps=BURN_IN + 100)
    initial = abs(errors[0, TWIST])
    assert np.abs(errors[BURN_IN:, TWIST]).max() < 1e-6 * initial


@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
def test_twist_error_variance_matches_the_filter_covariance(road_id, paper_model, settings):
    errors, variances = _simulate(paper_model(road_id), settings, noise=True)
    empirical = float(np.var(errors[BURN_IN:, TWIST]))
    predicted = float(np.mean(variances[BURN_IN:, TWIST]))
    ratio = empirical / predicted
    print(f"{road_id}: twist error variance empirical/filter = {ratio:.3f} "
          f"(filter sigma {np.sqrt(predicted):.2e} rad)")
    assert 0.5 < ratio < 2.0
    # small after burn-in: the twist at the tip-in is ~2e-2 rad
    assert np.sqrt(empirical) < 1e-3
    assert abs(float(np.mean(errors[BURN_IN:, TWIST]))) < 3.0 * np.sqrt(predicted / 50)  # unbiased
    # and the measured states too (all four: the filter is consistent in every direction)
    for i in range(4):
        assert 0.5 < np.var(errors[BURN_IN:, i]) / np.mean(variances[BURN_IN:, i]) < 2.0


@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
def test_steady_state_covariance_solves_the_dual_riccati_equation(road_id, paper_model, settings):
    m = paper_model(road_id)
    v, w = settings.measurement_cov, settings.process_cov
    x, s = np.zeros(4), settings.initial_cov.copy()
    for _ in range(1500):
        _, s_post, x, s = _filter_step(x, s, np.zeros(3), np.zeros(1), m, v, w)
    prior = solve_discrete_are(m.ad.T, MEASURED.T, w, v)
    assert np.abs(s - prior).max() < 1e-9 * np.abs(prior).max()
    # python-control's dlqe: the same P, and its predictor gain H = A S C' (C S C' + V)^-1
    # (paper eq. 14) is Ad times the filter's measurement-update gain.
    h, p_dlqe, _ = control.dlqe(m.ad, np.eye(4), MEASURED, w, v)
    assert np.abs(p_dlqe - prior).max() < 1e-9 * np.abs(prior).max()
    gain = np.column_stack([measurement_update(np.zeros(4), s, e, MEASURED, v)[0] for e in np.eye(3)])
    assert np.abs(m.ad @ gain - h).max() < 1e-8 * np.abs(h).max()
    # posterior = prior - prior C' (C prior C' + V)^-1 C prior
    innovation = MEASURED @ prior @ MEASURED.T + v
    posterior = prior - prior @ MEASURED.T @ np.linalg.solve(innovation, MEASURED @ prior)
    assert np.abs(s_post - posterior).max() < 1e-9 * np.abs(posterior).max()


def test_time_update_uses_the_operating_point_and_its_drift(paper_model, settings):
    """x+ = x0 + Ad (x - x0) + Bd du + Gamma f0, S+ = Ad S Ad' + W, symmetric."""
    m = paper_model("dry")
    rng = np.random.default_rng(5)
    x0 = np.asarray(m.state)
    x = x0 + rng.normal(size=4) * 0.01
    f0 = rng.normal(size=4)
    du = np.array([3.0])
    s = settings.initial_cov
    x_next, s_next = time_update(x, s, x0, m.ad, m.bd, m.gamma, f0, du, settings.process_cov)
    assert np.allclose(x_next, x0 + m.ad @ (x - x0) + m.bd @ du + m.gamma @ f0, rtol=1e-14, atol=1e-12)
    assert np.array_equal(s_next, s_next.T)
    assert np.allclose(s_next, m.ad @ s @ m.ad.T + settings.process_cov, rtol=1e-12, atol=0.0)
