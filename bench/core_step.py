"""Benchmark of the closed-loop core: controller compute time per 20 ms step, and
simulation speed (simulated seconds per wall second).

    python bench/core_step.py [--quick] [--controller alqt]

Prints medians and percentiles measured in this run; it asserts nothing (timings belong in
benchmarks, not in unit tests).  BLAS is limited to one thread, as in the ECU.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from antishuffle.closed_loop import run_closed_loop
from antishuffle.resources import config_file
from antishuffle.runtime import limit_blas_threads
from ecu.config import load_ecu_settings
from ecu.controller import AntiShuffleController, EcuInputs
from plant_sim.plant import Plant
from plant_sim.scenario import load_scenario
from plant_sim.sensors import SensorModel


def controller_step_times_us(controller: str, repeats: int) -> np.ndarray:
    """Time every controller.step() of the paper run (inputs recorded from a closed-loop
    simulation, replayed ``repeats`` times)."""
    scenario = load_scenario("paper")
    settings = load_ecu_settings(config_file("ecu.toml"))
    trace_inputs = []
    plant = Plant(scenario)
    sensors = SensorModel(scenario.params, 0.1, 0.02, seed=1)
    ctrl = AntiShuffleController(settings, controller)
    per_period = round(settings.period_s / scenario.plant_step_s)
    for _ in range(round(scenario.duration_s / settings.period_s)):
        r = sensors.read(plant.state)
        inputs = EcuInputs(r.engine_speed_rad_s, r.driven_wheel_speed_rad_s,
                           r.vehicle_speed_m_s(scenario.params.wheel_radius_m),
                           scenario.demand.torque_nm(plant.time_s))
        trace_inputs.append(inputs)
        out = ctrl.step(inputs)
        for _ in range(per_period):
            plant.step(out.compensation_nm)
    times = []
    for _ in range(repeats):
        ctrl = AntiShuffleController(settings, controller)
        for inputs in trace_inputs:
            t0 = time.perf_counter_ns()
            ctrl.step(inputs)
            times.append(time.perf_counter_ns() - t0)
    return np.asarray(times) / 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (CI smoke)")
    parser.add_argument("--controller", default="alqt")
    args = parser.parse_args()
    limit_blas_threads()
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()}, "
          f"numpy {np.__version__}, 1 BLAS thread")

    step_us = controller_step_times_us(args.controller, repeats=1 if args.quick else 5)
    p50, p99, pmax = np.percentile(step_us, [50, 99, 100])
    print(f"controller step ({args.controller}, N from config): n={step_us.size}  "
          f"median {p50:.0f} us  p99 {p99:.0f} us  max {pmax:.0f} us  "
          f"(p99 = {p99 / 20000:.1%} of the 20 ms period)")

    scenario = load_scenario("paper")
    settings = load_ecu_settings(config_file("ecu.toml"))
    plant = Plant(scenario)
    n = 4000 if args.quick else 20000
    t0 = time.perf_counter()
    for _ in range(n):
        plant.step(0.0)
    plant_x = n * scenario.plant_step_s / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    run_closed_loop(scenario, settings, args.controller)
    closed_x = scenario.duration_s / (time.perf_counter() - t0)
    print(f"plant alone (with its rigid reference): {plant_x:.1f} simulated s per wall s")
    print(f"closed loop paper run ({args.controller}): {closed_x:.1f} simulated s per wall s")


if __name__ == "__main__":
    main()
