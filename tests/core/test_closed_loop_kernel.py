"""The compiled closed loop (apps/closed_loop_kernel.py, ecu._kernels.ecu_period) against the
per-period loop that calls the controller and the plant from Python.

They run the same operations in the same order, so the traces must be *identical*, bit for
bit, not close: on the shipped and the tuned ECU configuration (mass estimate on), both
tangent models, every controller mode, the suites' scenarios, the fault paths (a slope
estimate outside its bounds, non-finite inputs), and across a hand-over of the state in
both directions.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.resources import config_file
from ecu import _kernels as kernels
from ecu.config import load_ecu_settings
from ecu.controller import AntiShuffleController, EcuInputs, available_modes
from plant_sim.scenario import load_scenario

SCENARIOS = ("paper", "soak", "suites/test/test-00.toml", "suites/test/test-05.toml", "suites/train/train-03.toml")


def _assert_same_trace(compiled, per_period) -> None:
    for field in dataclasses.fields(compiled):
        a, b = getattr(compiled, field.name), getattr(per_period, field.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), field.name
        else:
            assert a == b, field.name


def _settings(name: str):
    if name == "tuned":
        return load_ecu_settings(config_file("tuned/ecu.toml"))
    settings = load_ecu_settings(config_file("ecu.toml"))
    if name == "all_roads":
        return dataclasses.replace(settings, switch=settings.switch.model_copy(update={"tangent_model": "all_roads"}))
    return settings


def _scenario(name: str):
    return load_scenario(name if name in ("paper", "soak") else config_file(name))


@pytest.mark.parametrize("settings_name", ["table1", "tuned", "all_roads"])
@pytest.mark.parametrize("scenario_name", SCENARIOS)
def test_compiled_loop_is_the_per_period_loop(settings_name, scenario_name):
    settings, scenario = _settings(settings_name), _scenario(scenario_name)
    assert settings_name != "tuned" or settings.mass_estimator.enabled   # the mass path is covered
    for mode in available_modes(settings):
        compiled = run_closed_loop(scenario, settings, mode, seed=2, loop="compiled")
        _assert_same_trace(compiled, run_closed_loop(scenario, settings, mode, seed=2, loop="per_period"))


def test_fault_path_is_the_same():
    """Slope bounds the wet and cobble estimates leave: the ECU faults, ramps out and
    re-initializes, again and again; the compiled loop does exactly what the step does."""
    settings = _settings("table1")
    tight = dataclasses.replace(settings, rls=settings.rls.model_copy(update={"slope_bounds": (15.0, 40.0)}))
    compiled = run_closed_loop(_scenario("paper"), tight, "alqt", seed=1, loop="compiled")
    faults = int(np.count_nonzero(np.isnan(compiled.ecu_slope_estimate)))
    assert faults > 10, f"the bounds should fault the estimate (faults: {faults})"
    _assert_same_trace(compiled, run_closed_loop(_scenario("paper"), tight, "alqt", seed=1, loop="per_period"))


def test_progress_is_reported_without_changing_the_run():
    settings, scenario = _settings("table1"), _scenario("paper")
    times = []
    compiled = run_closed_loop(scenario, settings, "alqt", progress=times.append, loop="compiled")
    assert times == sorted(times) and len(times) >= scenario.duration_s - 1
    assert times[-1] == pytest.approx(scenario.duration_s)
    _assert_same_trace(compiled, run_closed_loop(scenario, settings, "alqt", loop="per_period"))


@pytest.mark.parametrize("settings_name", ["table1", "tuned"])
def test_state_hands_over_both_ways(settings_name):
    """Python steps, then compiled periods (from compiled_periods), then Python steps again
    (after resume), with non-finite inputs in the compiled stretch: the same outputs as
    Python steps all along."""
    settings = _settings(settings_name)
    rng = np.random.default_rng(4)
    inputs = []
    for k in range(120):
        w = 19.4 + 0.02 * k + 0.02 * rng.standard_normal()
        inputs.append(EcuInputs(engine_speed_rad_s=13.7 * w + 0.3 * rng.standard_normal(), wheel_speed_rad_s=w,
                                vehicle_speed_m_s=0.3 * w * 0.98, demand_torque_nm=25.0 + 60.0 * (k >= 30)))
    inputs[50] = dataclasses.replace(inputs[50], wheel_speed_rad_s=math.nan)
    inputs[51] = dataclasses.replace(inputs[51], demand_torque_nm=math.inf)
    python_only = AntiShuffleController(settings, "alqt")
    expected = [python_only.step(i).compensation_nm for i in inputs]

    handed = AntiShuffleController(settings, "alqt")
    got = [handed.step(i).compensation_nm for i in inputs[:20]]
    periods = handed.compiled_periods()
    for i in inputs[20:90]:
        compensation, _, _ = kernels.ecu_period(
            periods.est, periods.state, periods.x_prior, periods.s_prior, i.engine_speed_rad_s,
            i.wheel_speed_rad_s, i.vehicle_speed_m_s, i.demand_torque_nm, *periods.kernel_arguments())
        got.append(compensation)
    handed.resume(periods)
    got += [handed.step(i).compensation_nm for i in inputs[90:]]
    assert got == expected
    assert handed.export_state().switch == python_only.export_state().switch
    assert handed.model_mass_kg == python_only.model_mass_kg


def test_compiled_loop_refuses_what_it_cannot_run():
    settings, scenario = _settings("table1"), _scenario("paper")
    with pytest.raises(ValueError, match="fast backend"):
        run_closed_loop(scenario, settings, "alqt", backend="reference", loop="compiled")
    with pytest.raises(ValueError, match="unknown loop"):
        run_closed_loop(scenario, settings, "alqt", loop="fastest")
