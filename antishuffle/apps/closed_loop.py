"""The paper's experiment offline: plant and ECU core in one process, no bus.

The ECU is sampled every ``settings.period_s`` (20 ms) and its compensation is held
(zero-order hold) over the plant's 0.5 ms steps in between.  Sensor readings at t_k are
what the ECU sees at t_k; its command acts from t_k on (no transport delay offline).

With the compiled backends the periods run in compiled calls (closed_loop_kernel.py), with
the readable one, or a controller subclass, period by period from Python below.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from antishuffle.apps.closed_loop_kernel import run_compiled_periods
from antishuffle.physics._kernels import AVAILABLE
from antishuffle.resources import config_file
from ecu.config import EcuSettings, load_ecu_settings
from ecu.controller import AntiShuffleController, EcuInputs
from ecu.regimes import NO_COMPENSATION
from plant_sim.plant import Plant
from plant_sim.scenario import Scenario, load_scenario
from plant_sim.sensors import sensor_model
from plant_sim.trace import Trace, TraceRecorder

__all__ = ["LOOPS", "load_compiled_loop", "regime_names_of", "run_closed_loop"]

LOOPS = ("auto", "compiled", "per_period")


def regime_names_of(settings: EcuSettings) -> tuple[str, ...]:
    return (NO_COMPENSATION, *(r.name for r in settings.regimes))


def run_closed_loop(scenario: Scenario, settings: EcuSettings, mode: str, *,
                    seed: int | None = None, noise: bool | None = None,
                    progress: Callable[[float], None] | None = None, backend: str = "auto",
                    controller_type: type[AntiShuffleController] = AntiShuffleController,
                    loop: str = "auto") -> Trace:
    """Run ``scenario`` with the controller ``mode`` and return the trace.

    ``progress`` is called with the simulated time after every ECU period.  ``backend``
    ("auto", "fast" or "reference") selects the compiled or the readable implementation of
    both the ECU numerics and the plant (they agree to round-off: tests/core/test_kernels.py).
    ``controller_type`` may be a subclass (a study's faulty controller, for one).

    ``loop``: ``per_period`` calls the controller and the plant from Python every period;
    ``compiled`` runs the periods in compiled calls (apps.closed_loop_kernel, the same
    results to round-off); ``auto`` takes ``compiled`` where it can (the fast backend and
    this class's own step).
    """
    p = scenario.params
    controller = controller_type(settings, mode, backend=backend)
    plant = Plant(scenario, backend=backend)
    sensors = sensor_model(scenario, seed, noise)
    n_periods, per_period = scenario.periods(settings.period_s, (settings.source, "controller.period_s"))
    recorder = TraceRecorder(plant, regime_names_of(settings), n_periods, per_period)
    if loop not in LOOPS:
        raise ValueError(f"unknown loop {loop!r} (known: {', '.join(LOOPS)})")
    compilable = (controller_type is AntiShuffleController and controller.runs_compiled_periods
                  and plant.backend == "fast")
    if loop == "compiled" and not compilable:
        raise ValueError("the compiled loop needs the fast backend and the controller's own step")
    if loop != "per_period" and compilable:
        run_compiled_periods(controller, plant, sensors, recorder, n_periods, per_period, progress)
        return recorder.finish(mode)
    for _ in range(n_periods):
        reading = sensors.read(plant.state)
        out = controller.step(EcuInputs(
            engine_speed_rad_s=reading.engine_speed_rad_s,
            wheel_speed_rad_s=reading.driven_wheel_speed_rad_s,
            vehicle_speed_m_s=reading.vehicle_speed_m_s(p.wheel_radius_m),
            demand_torque_nm=scenario.demand.torque_nm(plant.time_s)))
        recorder.ecu_sample(out.compensation_nm, out.slope_estimate, out.regime)
        recorder.plant_steps(out.compensation_nm, per_period)   # plant_row + Plant.step, per_period times
        if progress is not None:
            progress(plant.time_s)
    return recorder.finish(mode)


def load_compiled_loop() -> None:
    """Load the compiled loop (from numba's cache, else compile it) now rather than in the
    first run that needs it (a batch worker's first job): two periods of ``paper``."""
    if AVAILABLE:
        settings = load_ecu_settings(config_file("ecu.toml"))
        short = dataclasses.replace(load_scenario("paper"), duration_s=2 * settings.period_s)
        run_closed_loop(short, settings, "alqt", backend="fast", loop="compiled")
