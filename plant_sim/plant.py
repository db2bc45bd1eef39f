"""The nonlinear plant (eq. 1) and its rigid reference, integrated together over a scenario.

Fixed-step RK4 at ``scenario.plant_step_s`` (0.5 ms by default; plant-spec: agrees with a
stiff solver to better than 1e-8).  The engine torque is the driver's demand, sampled where
RK4 evaluates it, plus the compensation held over the step (zero-order hold of the ECU's
command).  The reference sees the demand alone.
"""

from __future__ import annotations

from antishuffle.physics.driveline import (
    DrivelineState,
    RigidState,
    derivative,
    longitudinal_accel_m_s2,
    quasi_static_state,
    rigid_derivative,
    rk4_step,
)
from plant_sim.scenario import Scenario


class Plant:
    """The car under test plus its rigid-driveline twin (the reference of the metrics)."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        first_road = scenario.roads[scenario.schedule.road_ids[0]].tyre
        self.state: DrivelineState = quasi_static_state(
            scenario.initial_speed_m_s, scenario.initial_torque_nm, first_road, scenario.params)
        self.reference = RigidState(self.state.wheel_speed_rad_s, self.state.vehicle_speed_m_s)
        self.step_index = 0
        self.distance_m = 0.0
        self.road_index = 0

    @property
    def time_s(self) -> float:
        return self.step_index * self.scenario.plant_step_s

    @property
    def road_id(self) -> str:
        return self.scenario.schedule.road_ids[self.road_index]

    def step(self, compensation_nm: float) -> None:
        """Advance one plant step with the compensation held."""
        sc = self.scenario
        h = sc.plant_step_s
        t = self.time_s
        self.road_index = sc.schedule.index_at(t, self.distance_m)
        tyre = sc.roads[self.road_id].tyre
        # The torque over [t, t + h]: a demand step at exactly t + h belongs to the next step,
        # so the end sample is the left limit (else RK4's k4 sees the new torque a step early).
        t_end = (self.step_index + 1) * h
        demand = (sc.demand.torque_nm(t), sc.demand.torque_nm(t + 0.5 * h),
                  sc.demand.torque_nm(t_end, left_limit=True))
        engine = tuple(d + compensation_nm for d in demand)
        v_before = self.state.vehicle_speed_m_s
        self.state = rk4_step(self.state, engine, tyre, sc.params, h, derivative)
        self.reference = rk4_step(self.reference, demand, tyre, sc.params, h, rigid_derivative)
        self.distance_m += 0.5 * h * (v_before + self.state.vehicle_speed_m_s)
        self.step_index += 1
        self.road_index = sc.schedule.index_at(self.time_s, self.distance_m)

    def acceleration_m_s2(self) -> float:
        return longitudinal_accel_m_s2(self.state, self.scenario.roads[self.road_id].tyre,
                                       self.scenario.params)
