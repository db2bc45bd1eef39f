"""Numerical faults inside the ECU are caught, reset the estimator, and never reach the bus."""

from __future__ import annotations

import math

import numpy as np
import pytest

import ecu.controller as controller_module
from ecu.controller import AntiShuffleController, EcuInputs
from ecu.friction import FrictionSample
from ecu.rhlqt import FirstMove

INPUTS = EcuInputs(engine_speed_rad_s=229.7, wheel_speed_rad_s=16.70, vehicle_speed_m_s=5.0, demand_torque_nm=90.0)


def _warm(settings, steps: int = 20, backend: str = "auto") -> AntiShuffleController:
    ctrl = AntiShuffleController(settings, "alqt", backend=backend)
    for k in range(steps):
        out = ctrl.step(EcuInputs(INPUTS.engine_speed_rad_s + 0.3 * math.sin(k), INPUTS.wheel_speed_rad_s,
                                  INPUTS.vehicle_speed_m_s, INPUTS.demand_torque_nm))
    assert out.active and not out.numeric_fault
    return ctrl


def _assert_safe_then_recovers(ctrl, settings, first):
    assert first.numeric_fault and not first.active and math.isfinite(first.compensation_nm)
    outs = [ctrl.step(INPUTS) for _ in range(5)]
    assert all(math.isfinite(o.compensation_nm) for o in outs)
    assert not outs[-1].numeric_fault and outs[-1].active   # re-initialized from the measurements


def test_nan_in_the_estimator(settings):
    ctrl = _warm(settings)
    before = ctrl._compensation_nm
    ctrl._x_prior[2] = math.nan
    out = ctrl.step(INPUTS)
    assert abs(out.compensation_nm) <= abs(before)   # ramps toward 0, within the rate limit
    assert abs(out.compensation_nm - before) <= settings.envelope.max_rate_nm_s * settings.period_s + 1e-9
    _assert_safe_then_recovers(ctrl, settings, out)


def test_inf_in_the_covariance(settings):
    ctrl = _warm(settings)
    ctrl._s_prior[1, 1] = math.inf
    _assert_safe_then_recovers(ctrl, settings, ctrl.step(INPUTS))


def test_failed_riccati_step(settings, monkeypatch):
    ctrl = _warm(settings, backend="reference")   # the readable path calls first_move()
    calls = {"n": 0}
    real = controller_module.first_move

    def failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 1:
            raise np.linalg.LinAlgError("singular matrix")
        return real(*args, **kwargs)

    monkeypatch.setattr(controller_module, "first_move", failing)
    _assert_safe_then_recovers(ctrl, settings, ctrl.step(INPUTS))


def test_ill_conditioned_riccati_gives_no_unbounded_command(settings, monkeypatch):
    """A gain blown up to 1e12 (an ill-conditioned step) is bounded by the envelope, not sent."""
    ctrl = _warm(settings, backend="reference")
    real = controller_module.first_move

    def huge(*args, **kwargs):
        move = real(*args, **kwargs)
        return FirstMove(move.feedback * 1e12, move.feedforward_nm, move.cost_to_go)

    monkeypatch.setattr(controller_module, "first_move", huge)
    previous = ctrl._compensation_nm
    out = ctrl.step(INPUTS)
    assert abs(out.compensation_nm) <= settings.envelope.max_abs_nm
    assert abs(out.compensation_nm - previous) <= settings.envelope.max_rate_nm_s * settings.period_s + 1e-9


def test_slope_outside_physical_bounds_resets_the_road_estimate(settings, monkeypatch):
    ctrl = _warm(settings)
    monkeypatch.setattr(ctrl._friction, "update", lambda *a, **k: FrictionSample(slip=0.01, friction=5.0))
    out = ctrl.step(INPUTS)
    assert out.numeric_fault and math.isfinite(out.compensation_nm)
    assert ctrl._rls.slope == settings.rls.initial_slope
    assert ctrl._rls.covariance == settings.rls.initial_covariance


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_never_reaches_the_output(settings, bad):
    ctrl = _warm(settings)
    out = ctrl.step(EcuInputs(bad, INPUTS.wheel_speed_rad_s, INPUTS.vehicle_speed_m_s, INPUTS.demand_torque_nm))
    assert math.isfinite(out.compensation_nm) and not out.active
