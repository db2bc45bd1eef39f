"""The nonlinear plant (eq. 1) and its rigid reference, integrated together over a scenario.

Fixed-step RK4 at ``scenario.plant_step_s`` (0.5 ms by default; plant-spec: agrees with a
stiff solver to better than 1e-8).  The engine torque is the driver's demand, sampled where
RK4 evaluates it, plus the compensation held over the step (zero-order hold of the ECU's
command).  The reference sees the demand alone.

Two backends compute the same steps: ``reference`` (``rk4_step`` of antishuffle.physics.driveline
on floats, the readable reference) and ``fast`` (the same RK4 compiled with numba in
antishuffle.physics._kernels, many steps per call with ``advance``, the tyre's Magic Formula
read from a table: the two agree to 1e-10 of each quantity's scale).  ``auto`` picks ``fast``
when numba is installed.
"""

from __future__ import annotations

import numpy as np

from antishuffle.physics import _kernels as kern
from antishuffle.physics.driveline import (
    MIN_ROLLING_SPEED_M_S,
    DrivelineState,
    RigidState,
    derivative,
    longitudinal_accel_m_s2,
    quasi_static_state,
    rigid_derivative,
    rk4_step,
    slip_ratio,
)
from plant_sim.scenario import Scenario

BACKENDS = kern.BACKENDS


def resolve_backend(backend: str) -> str:
    """See ``antishuffle.physics._kernels.resolve_backend``."""
    return kern.resolve_backend(backend, "plant")


RK4_STABILITY_LIMIT = 2.785   # |lambda| h of classic RK4 on the negative real axis


def slip_pole_rad_s(trace, params) -> np.ndarray:
    """|lambda| of the tyre-slip pole at every recorded plant step of a ``plant_sim.trace.Trace``:
    the tyre term of the wheel row of eq. 3's Jacobian, Fz mu'(s) x4 / (J2 x2^2), the fastest
    eigenvalue of eq. 1 (docs/plant-spec.md: about -7200/v rad/s on dry asphalt).  Where
    ``plant_step_s`` times it exceeds RK4_STABILITY_LIMIT the plant's integration is wrong."""
    wheel = np.maximum(trace.wheel_speed_rad_s, MIN_ROLLING_SPEED_M_S / params.wheel_radius_m)
    return (params.normal_load_n * np.maximum(trace.true_slope, 0.0) * np.abs(trace.vehicle_speed_m_s)
            / (params.wheel_inertia_kg_m2 * wheel * wheel))


class Plant:
    """The car under test plus its rigid-driveline twin (the reference of the metrics)."""

    def __init__(self, scenario: Scenario, *, backend: str = "auto") -> None:
        self.scenario = scenario
        self.backend = resolve_backend(backend)
        first_road = scenario.roads[scenario.schedule.road_ids[0]].tyre
        start = quasi_static_state(scenario.initial_speed_m_s, scenario.initial_torque_nm, first_road,
                                   scenario.params)
        # x1..x4, rigid twin (wheel, vehicle speed), distance: one vector for both backends
        self._x = np.array([*start, start.wheel_speed_rad_s, start.vehicle_speed_m_s, 0.0], dtype=np.float64)
        self.step_index = 0
        self.road_index = 0
        if self.backend == "fast":
            kern.ensure_compiled()  # at construction: never inside the first (timed) period
            self._consts = kern.pack_plant(scenario)

    # -- state -------------------------------------------------------------------------------
    @property
    def state(self) -> DrivelineState:
        return DrivelineState._make(self._x[:4].tolist())

    @state.setter
    def state(self, value: DrivelineState) -> None:
        self._x[:4] = value

    @property
    def reference(self) -> RigidState:
        return RigidState._make(self._x[4:6].tolist())

    @reference.setter
    def reference(self, value: RigidState) -> None:
        self._x[4:6] = value

    @property
    def distance_m(self) -> float:
        return float(self._x[6])

    @distance_m.setter
    def distance_m(self, value: float) -> None:
        self._x[6] = value

    @property
    def time_s(self) -> float:
        return self.step_index * self.scenario.plant_step_s

    @property
    def road_id(self) -> str:
        return self.scenario.schedule.road_ids[self.road_index]

    # -- stepping ----------------------------------------------------------------------------
    def step(self, compensation_nm: float) -> None:
        """Advance one plant step with the compensation held."""
        if self.backend == "fast":
            self.advance(1, compensation_nm)
        else:
            self._python_step(compensation_nm)

    def advance(self, n_steps: int, compensation_nm: float, *, record: np.ndarray | None = None,
                road_record: np.ndarray | None = None, row: int = 0) -> None:
        """``n_steps`` steps with the compensation held.  With ``record`` (a block of
        ``antishuffle.physics._kernels.RECORD_ROWS`` rows, see plant_sim.trace) and
        ``road_record``, the state at the start of each step is written to columns ``row``..."""
        if self.backend != "fast":
            for n in range(n_steps):
                if record is not None:
                    self._python_record(compensation_nm, record, road_record, row + n)
                self._python_step(compensation_nm)
            return
        if record is None:
            record, road_record, row = kern._EMPTY_RECORD, kern._EMPTY_ROADS, 0
        self.step_index, self.road_index = kern.plant_advance(self._x, self.step_index, n_steps,
                                                              float(compensation_nm), self._consts, record,
                                                              road_record, row)

    def kernel_view(self) -> tuple[np.ndarray, np.ndarray]:
        """The state vector and the packed scenario that a compiled caller advances with
        ``antishuffle.physics._kernels.plant_advance`` (fast backend); ``advanced_to`` after it."""
        if self.backend != "fast":
            raise ValueError("the plant's kernel view needs the fast backend")
        return self._x, self._consts

    def advanced_to(self, step_index: int, road_index: int) -> None:
        """A compiled caller has advanced the state vector of ``kernel_view`` to ``step_index``,
        with ``road_index`` under the car (what plant_advance returns)."""
        self.step_index, self.road_index = step_index, road_index

    def record_row(self, compensation_nm: float, record: np.ndarray, road_record: np.ndarray, row: int) -> None:
        """Write the state now (what ``advance`` records before a step) to column ``row``."""
        if self.backend != "fast":
            self._python_record(compensation_nm, record, road_record, row)
            return
        kern.plant_record_row(self._x, self.step_index, float(compensation_nm), self._consts, record,
                              road_record, row)

    def acceleration_m_s2(self) -> float:
        return longitudinal_accel_m_s2(self.state, self.scenario.roads[self.road_id].tyre,
                                       self.scenario.params)

    # -- the reference backend (plain floats) -------------------------------------------------
    def _python_step(self, compensation_nm: float) -> None:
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
        state = self.state
        v_before = state.vehicle_speed_m_s
        state = rk4_step(state, engine, tyre, sc.params, h, derivative)
        self.state = state
        self.reference = rk4_step(self.reference, demand, tyre, sc.params, h, rigid_derivative)
        self.distance_m += 0.5 * h * (v_before + state.vehicle_speed_m_s)
        self.step_index += 1
        self.road_index = sc.schedule.index_at(self.time_s, self.distance_m)

    def _python_record(self, compensation_nm: float, record: np.ndarray, road_record: np.ndarray,
                       row: int) -> None:
        sc = self.scenario
        state = self.state
        reference = self.reference
        t = self.time_s
        road_index = sc.schedule.index_at(t, self.distance_m)
        tyre = sc.roads[sc.schedule.road_ids[road_index]].tyre
        demand = sc.demand.torque_nm(t)
        record[:, row] = (t, *state, longitudinal_accel_m_s2(state, tyre, sc.params), demand + compensation_nm,
                          demand, tyre.slope(slip_ratio(state.wheel_speed_rad_s, state.vehicle_speed_m_s,
                                                        sc.params.wheel_radius_m)),
                          reference.wheel_speed_rad_s, reference.vehicle_speed_m_s)
        road_record[row] = road_index
