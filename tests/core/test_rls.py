"""Recursive least squares of the slope (eq. 17-19): recovery, tracking with forgetting, the cap."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecu.rls import RlsState, rls_update


def _run(state, regressors, observations, forgetting, max_covariance):
    history = []
    for phi, y in zip(regressors, observations):
        state = rls_update(state, phi, y, forgetting, max_covariance)
        history.append(state)
    return history


def test_recovers_a_planted_slope_from_noisy_data():
    """y = theta phi + noise with slip-like regressors; no forgetting: plain least squares."""
    rng = np.random.default_rng(11)
    theta = 17.3
    phi = rng.uniform(0.002, 0.05, size=2000)
    y = theta * phi + rng.normal(scale=0.01, size=phi.size)
    final = _run(RlsState(5.0, 1e6), phi, y, 1.0, 1e9)[-1]
    batch = float(phi @ y / (phi @ phi))        # least squares through the origin
    assert final.slope == pytest.approx(batch, rel=1e-4)   # the prior is worth ~1e-6 of the data
    assert final.slope == pytest.approx(theta, abs=4.0 * 0.01 / math.sqrt(phi @ phi))
    # P is the parameter variance per unit noise variance: 1 / sum(phi^2)
    assert final.covariance == pytest.approx(1.0 / (1e-6 + phi @ phi), rel=1e-9)


def test_tracks_a_step_in_the_slope_with_the_configured_forgetting(settings):
    """The controller feeds phi = 1, y = mu / s (ecu.controller).  In steady state the gain is
    1 - lambda, so after a step the error falls as lambda^k: with lambda = 0.85 it is within
    5 % after ln(0.05) / ln(lambda) = 18.4 updates, i.e. 2.8 / (1 - lambda) -- 0.37 s at 50 Hz."""
    cfg = settings.rls
    lam = cfg.forgetting
    state = RlsState(cfg.initial_slope, cfg.initial_covariance)
    before, after = 30.0, 10.0
    history = _run(state, [1.0] * 100, [before] * 100, lam, cfg.max_covariance)
    assert history[-1].slope == pytest.approx(before, rel=1e-9)
    history = _run(history[-1], [1.0] * 60, [after] * 60, lam, cfg.max_covariance)
    errors = np.array([abs(s.slope - after) / abs(before - after) for s in history])
    expected_steps = math.ceil(math.log(0.05) / math.log(lam))     # 19 for lambda = 0.85
    first_within = int(np.flatnonzero(errors < 0.05)[0]) + 1
    assert first_within == expected_steps
    assert expected_steps <= 3.0 / (1.0 - lam)
    assert np.allclose(errors, lam ** np.arange(1, 61), rtol=1e-6, atol=1e-12)


def test_tracks_a_step_through_noise(settings):
    cfg = settings.rls
    rng = np.random.default_rng(2)
    state = RlsState(cfg.initial_slope, cfg.initial_covariance)
    y = np.concatenate([np.full(200, 30.0), np.full(200, 10.0)]) + rng.normal(scale=1.0, size=400)
    slopes = np.array([s.slope for s in _run(state, np.ones(400), y, cfg.forgetting, cfg.max_covariance)])
    settle = math.ceil(3.0 / (1.0 - cfg.forgetting))
    # stationary noise of the estimate: sigma * sqrt((1 - lambda) / (1 + lambda)) ~ 0.29
    assert np.abs(slopes[100:200] - 30.0).max() < 1.5
    assert np.abs(slopes[200 + settle:] - 10.0).max() < 1.5
    assert slopes[200 + 5] > 13.0      # a memory: not a one-step jump


def test_covariance_is_capped_without_excitation(settings):
    """phi = 0 carries no information: P grows by 1/lambda per step, up to max_covariance,
    and the estimate does not move."""
    cfg = settings.rls
    state = RlsState(12.0, cfg.initial_covariance)
    history = _run(state, [0.0] * 200, [5.0] * 200, cfg.forgetting, cfg.max_covariance)
    covariances = np.array([s.covariance for s in history])
    assert covariances[0] == pytest.approx(cfg.initial_covariance / cfg.forgetting)
    assert covariances.max() == cfg.max_covariance
    assert covariances[-1] == cfg.max_covariance
    assert all(s.slope == 12.0 for s in history)
    # once excited again, the capped P makes it adapt at once (no wind-up beyond the cap)
    fresh = rls_update(history[-1], 1.0, 20.0, cfg.forgetting, cfg.max_covariance)
    assert fresh.slope == pytest.approx(20.0, abs=8.0 * 1e-4)
