"""Tyre-force estimate from bus signals only: the input to the road-slope RLS.

The paper's force estimator (its ref. [13]) is not given.  This one needs no shaft state:
adding the engine equation of eq. 1 times i/2 to the wheel equation removes the shaft
torque, and integrating over one ECU period gives the exact momentum balance

    (i/2) J1 (x1[k] - x1[k-1]) + J2 (x2[k] - x2[k-1])
        = Ts * [ (i/2) (Te - b1 x1) - b2 x2 - r Fx ]   averaged over the period,

so, with interval averages taken as the mean of the two samples and Te the torque applied
over the period (demand + the compensation sent),

    r Fx = (i/2)(Te - b1 x1) - b2 x2 - ((i/2) J1 dx1 + J2 dx2) / Ts,     mu = Fx / Fz.

The slip of the same interval comes from the driven and non-driven wheel speeds, and the
vehicle's mean acceleration over it from the change of the vehicle speed (what the mass
estimate of ``ecu.mass`` pairs with the force).  All of them are low-pass filtered with the
same first-order filter, which keeps them paired (LTI filters commute with the balance)
while averaging the speed-sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from antishuffle.physics import VehicleParams
from antishuffle.physics.driveline import slip_ratio


@dataclass(frozen=True, slots=True)
class FrictionSample:
    slip: float      # filtered slip ratio over the last period
    friction: float  # filtered friction coefficient mu = Fx / Fz
    tyre_force_n: float = math.nan          # filtered Fx of one driven wheel
    vehicle_speed_m_s: float = math.nan     # filtered mean vehicle speed of the period
    vehicle_accel_m_s2: float = math.nan    # filtered mean vehicle acceleration of the period


@dataclass(frozen=True, slots=True)
class FrictionState:
    """What the estimator carries from one period to the next."""

    previous: tuple[float, float, float] | None   # last period's engine, wheel, vehicle speed
    filtered: tuple[float, float, float, float] | None   # filtered slip, Fx, vehicle speed, acceleration


class FrictionEstimator:
    """Filtered (slip, mu) pairs, one per ECU period."""

    def __init__(self, params: VehicleParams, dt_s: float, filter_time_constant_s: float) -> None:
        self._p = params
        self._dt_s = dt_s
        self._alpha = dt_s / (filter_time_constant_s + dt_s)
        self.reset()

    def reset(self) -> None:
        self._previous: tuple[float, float, float] | None = None
        self._filtered: tuple[float, float, float, float] | None = None   # slip, Fx, v, dv/dt

    def use_params(self, params: VehicleParams) -> None:
        """Continue with another model of the car (a new mass estimate: Fz = M g / 4)."""
        self._p = params

    @property
    def state(self) -> FrictionState:
        return FrictionState(self._previous, self._filtered)

    @state.setter
    def state(self, value: FrictionState) -> None:
        self._previous, self._filtered = value.previous, value.filtered

    def update(self, engine_speed_rad_s: float, wheel_speed_rad_s: float, vehicle_speed_m_s: float,
               applied_torque_nm: float) -> FrictionSample | None:
        """Feed the samples at t_k and the torque applied over [t_{k-1}, t_k]; ``None`` until
        two samples exist."""
        p = self._p
        previous = self._previous
        self._previous = (engine_speed_rad_s, wheel_speed_rad_s, vehicle_speed_m_s)
        if previous is None:
            return None
        x1_prev, x2_prev, v_prev = previous
        x1 = 0.5 * (engine_speed_rad_s + x1_prev)
        x2 = 0.5 * (wheel_speed_rad_s + x2_prev)
        v = 0.5 * (vehicle_speed_m_s + v_prev)
        half_i = 0.5 * p.gear_ratio
        momentum_rate = (half_i * p.engine_inertia_kg_m2 * (engine_speed_rad_s - x1_prev)
                         + p.wheel_inertia_kg_m2 * (wheel_speed_rad_s - x2_prev)) / self._dt_s
        wheel_force_torque = (half_i * (applied_torque_nm - p.engine_friction_nm_s_rad * x1)
                              - p.wheel_friction_nm_s_rad * x2 - momentum_rate)
        slip = slip_ratio(x2, v, p.wheel_radius_m)
        force = wheel_force_torque / p.wheel_radius_m
        speed = v
        accel = (vehicle_speed_m_s - v_prev) / self._dt_s
        f = self._filtered
        if f is not None:
            a = self._alpha
            slip = f[0] + a * (slip - f[0])
            force = f[1] + a * (force - f[1])
            speed = f[2] + a * (speed - f[2])
            accel = f[3] + a * (accel - f[3])
        self._filtered = (slip, force, speed, accel)
        return FrictionSample(slip=slip, friction=force / p.normal_load_n, tyre_force_n=force,
                              vehicle_speed_m_s=speed, vehicle_accel_m_s2=accel)
