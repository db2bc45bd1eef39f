"""The paper's experiment offline: plant and ECU core in one process, no bus.

The ECU is sampled every ``settings.period_s`` (20 ms) and its compensation is held
(zero-order hold) over the plant's 0.5 ms steps in between.  Sensor readings at t_k are
what the ECU sees at t_k; its command acts from t_k on (no transport delay offline).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from antishuffle.physics.driveline import slip_ratio
from ecu.config import EcuSettings
from ecu.controller import AntiShuffleController, EcuInputs, EcuOutput
from plant_sim.plant import Plant
from plant_sim.scenario import Scenario
from plant_sim.sensors import SensorModel


@dataclass
class Trace:
    """A run, sampled at the plant step (``t_s`` ...) and at the ECU period (``ecu_*``)."""

    scenario: str
    controller: str
    road_ids: tuple[str, ...]
    regime_names: tuple[str, ...]
    tip_ins_s: list[float]
    t_s: np.ndarray
    engine_speed_rad_s: np.ndarray
    wheel_speed_rad_s: np.ndarray
    shaft_twist_rad: np.ndarray
    vehicle_speed_m_s: np.ndarray
    accel_m_s2: np.ndarray
    engine_torque_nm: np.ndarray
    demand_torque_nm: np.ndarray
    road_index: np.ndarray
    true_slope: np.ndarray
    ref_wheel_speed_rad_s: np.ndarray
    ref_vehicle_speed_m_s: np.ndarray
    ecu_t_s: np.ndarray = field(default=None)
    ecu_compensation_nm: np.ndarray = field(default=None)
    ecu_slope_estimate: np.ndarray = field(default=None)
    ecu_regime_index: np.ndarray = field(default=None)
    ecu_estimated_twist_rad: np.ndarray = field(default=None)
    ecu_road_index: np.ndarray = field(default=None)
    ecu_true_slope: np.ndarray = field(default=None)


def run_closed_loop(scenario: Scenario, settings: EcuSettings, mode: str, *,
                    seed: int | None = None, noise: bool | None = None,
                    progress: Callable[[float], None] | None = None) -> Trace:
    """Run ``scenario`` with the controller ``mode`` and return the trace.

    ``seed`` and ``noise`` override the scenario's noise section; ``progress`` is called with
    the simulated time after every ECU period.
    """
    p = scenario.params
    controller = AntiShuffleController(settings, mode)
    plant = Plant(scenario)
    sensors = SensorModel(
        p, scenario.noise.engine_speed_sigma_rad_s, scenario.noise.wheel_speed_sigma_rad_s,
        seed=scenario.noise.seed if seed is None else seed,
        enabled=scenario.noise.enabled if noise is None else noise)
    regime_names = ("none", *(r.name for r in settings.regimes))

    h = scenario.plant_step_s
    per_period = round(settings.period_s / h)
    if abs(per_period * h - settings.period_s) > 1e-12:
        raise ValueError(f"ECU period {settings.period_s} s is not a multiple of the plant step {h} s")
    n_periods = round(scenario.duration_s / settings.period_s)
    n = n_periods * per_period
    plant_cols = {name: np.empty(n) for name in (
        "t_s", "engine_speed_rad_s", "wheel_speed_rad_s", "shaft_twist_rad", "vehicle_speed_m_s",
        "accel_m_s2", "engine_torque_nm", "demand_torque_nm", "true_slope",
        "ref_wheel_speed_rad_s", "ref_vehicle_speed_m_s")}
    road_index = np.empty(n, dtype=np.int32)
    ecu_cols = {name: np.empty(n_periods) for name in (
        "ecu_t_s", "ecu_compensation_nm", "ecu_slope_estimate", "ecu_estimated_twist_rad",
        "ecu_true_slope")}
    ecu_regime = np.empty(n_periods, dtype=np.int32)
    ecu_road = np.empty(n_periods, dtype=np.int32)

    row = 0
    for k in range(n_periods):
        t_k = plant.time_s
        reading = sensors.read(plant.state)
        out: EcuOutput = controller.step(EcuInputs(
            engine_speed_rad_s=reading.engine_speed_rad_s,
            wheel_speed_rad_s=reading.driven_wheel_speed_rad_s,
            vehicle_speed_m_s=reading.vehicle_speed_m_s(p.wheel_radius_m),
            demand_torque_nm=scenario.demand.torque_nm(t_k)))
        tyre = scenario.roads[plant.road_id].tyre
        ecu_cols["ecu_t_s"][k] = t_k
        ecu_cols["ecu_compensation_nm"][k] = out.compensation_nm
        ecu_cols["ecu_slope_estimate"][k] = out.slope_estimate
        ecu_cols["ecu_estimated_twist_rad"][k] = out.estimated_state[2]
        ecu_cols["ecu_true_slope"][k] = tyre.slope(slip_ratio(
            plant.state.wheel_speed_rad_s, plant.state.vehicle_speed_m_s, p.wheel_radius_m))
        ecu_regime[k] = regime_names.index(out.regime)
        ecu_road[k] = plant.road_index
        for _ in range(per_period):
            _record(plant_cols, road_index, row, plant, out.compensation_nm)
            plant.step(out.compensation_nm)
            row += 1
        if progress is not None:
            progress(plant.time_s)

    return Trace(
        scenario=scenario.name, controller=mode, road_ids=scenario.schedule.road_ids,
        regime_names=regime_names, tip_ins_s=scenario.demand.tip_ins_s(),
        road_index=road_index, ecu_regime_index=ecu_regime, ecu_road_index=ecu_road,
        **plant_cols, **ecu_cols)


def _record(cols: dict[str, np.ndarray], road_index: np.ndarray, row: int, plant: Plant,
            compensation_nm: float) -> None:
    sc = plant.scenario
    state = plant.state
    t = plant.time_s
    tyre = sc.roads[plant.road_id].tyre
    demand = sc.demand.torque_nm(t)
    cols["t_s"][row] = t
    cols["engine_speed_rad_s"][row] = state.engine_speed_rad_s
    cols["wheel_speed_rad_s"][row] = state.wheel_speed_rad_s
    cols["shaft_twist_rad"][row] = state.shaft_twist_rad
    cols["vehicle_speed_m_s"][row] = state.vehicle_speed_m_s
    cols["accel_m_s2"][row] = plant.acceleration_m_s2()
    cols["engine_torque_nm"][row] = demand + compensation_nm
    cols["demand_torque_nm"][row] = demand
    cols["true_slope"][row] = tyre.slope(slip_ratio(state.wheel_speed_rad_s, state.vehicle_speed_m_s,
                                                    sc.params.wheel_radius_m))
    cols["ref_wheel_speed_rad_s"][row] = plant.reference.wheel_speed_rad_s
    cols["ref_vehicle_speed_m_s"][row] = plant.reference.vehicle_speed_m_s
    road_index[row] = plant.road_index
