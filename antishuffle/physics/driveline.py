"""The nonlinear 3-DOF driveline + vehicle model (Hao et al. 2019, eq. 1) and its rigid twin.

State of the flexible model, as in the paper::

    engine_speed_rad_s   x1   crankshaft speed
    wheel_speed_rad_s    x2   driven-wheel speed (both driven wheels alike)
    shaft_twist_rad      x3   engine angle / i - wheel angle
    vehicle_speed_m_s    x4

Sign conventions: positive torque drives the car forward; positive slip means the driven
wheel turns faster than the road passes under it (traction).  Functions here work on plain
floats (the plant integrates 2000 steps per simulated second in pure Python) and are pure.
"""

from __future__ import annotations

from typing import NamedTuple

from antishuffle.physics.tyre import MagicFormula
from antishuffle.physics.vehicle import VehicleParams

# Below this rolling speed the slip ratio's denominator is held, so that a standing wheel
# gives a finite slip.  All shipped scenarios stay far above it.
MIN_ROLLING_SPEED_M_S = 0.5


class DrivelineState(NamedTuple):
    engine_speed_rad_s: float
    wheel_speed_rad_s: float
    shaft_twist_rad: float
    vehicle_speed_m_s: float


class RigidState(NamedTuple):
    """State of the rigid-driveline model (kr -> infinity, engine speed = i * wheel speed)."""

    wheel_speed_rad_s: float
    vehicle_speed_m_s: float


def slip_ratio(wheel_speed_rad_s: float, vehicle_speed_m_s: float, wheel_radius_m: float) -> float:
    """Driving slip s = (r x2 - x4) / (r x2) (eq. 1), with the denominator held above
    ``MIN_ROLLING_SPEED_M_S``."""
    rolling = wheel_radius_m * wheel_speed_rad_s
    return (rolling - vehicle_speed_m_s) / max(rolling, MIN_ROLLING_SPEED_M_S)


def aero_drag_n(vehicle_speed_m_s: float, p: VehicleParams) -> float:
    """Aerodynamic drag 0.5 cd Ac rho x4 |x4| (eq. 1): the part of the resistance that does not scale with M."""
    v = vehicle_speed_m_s
    return 0.5 * p.drag_coefficient * p.frontal_area_m2 * p.air_density_kg_m3 * v * abs(v)


def resistance_force_n(vehicle_speed_m_s: float, p: VehicleParams) -> float:
    """Drag plus rolling resistance, 0.5 cd Ac rho x4^2 + M cr1 + M cr2 x4 (eq. 1 as printed).

    The paper prints the rolling term as ``M*cr1 + M*cr2*x4`` (an acceleration times mass);
    kept as printed, with cr1 in m/s^2 and cr2 in 1/s.
    """
    v = vehicle_speed_m_s
    return aero_drag_n(v, p) + p.mass_kg * (p.rolling_coeff + p.rolling_coeff_per_speed * v)


def traction_force_n(
    wheel_speed_rad_s: float, vehicle_speed_m_s: float, road: MagicFormula, p: VehicleParams
) -> float:
    """Fx = Fz mu(s) of one driven wheel."""
    s = slip_ratio(wheel_speed_rad_s, vehicle_speed_m_s, p.wheel_radius_m)
    return p.normal_load_n * road.friction(s)


def shaft_torque_nm(
    engine_speed_rad_s: float, wheel_speed_rad_s: float, shaft_twist_rad: float, p: VehicleParams
) -> float:
    """Torque in one half-shaft: kr x3 + cr (x1 / i - x2)."""
    twist_rate = engine_speed_rad_s / p.gear_ratio - wheel_speed_rad_s
    return p.shaft_stiffness_nm_rad * shaft_twist_rad + p.shaft_damping_nm_s_rad * twist_rate


def derivative(
    state: DrivelineState, engine_torque_nm: float, road: MagicFormula, p: VehicleParams
) -> DrivelineState:
    """Time derivative of the flexible model, eq. 1.

    x1' = (Te - b1 x1 - 2 T_shaft / i) / J1
    x2' = (T_shaft - b2 x2 - r Fx) / J2
    x3' = x1 / i - x2
    x4' = (2 Fx - F_resist) / M
    """
    x1, x2, x3, x4 = state
    t_shaft = shaft_torque_nm(x1, x2, x3, p)
    fx = traction_force_n(x2, x4, road, p)
    return DrivelineState(
        (engine_torque_nm - p.engine_friction_nm_s_rad * x1 - 2.0 * t_shaft / p.gear_ratio)
        / p.engine_inertia_kg_m2,
        (t_shaft - p.wheel_friction_nm_s_rad * x2 - p.wheel_radius_m * fx) / p.wheel_inertia_kg_m2,
        x1 / p.gear_ratio - x2,
        (2.0 * fx - resistance_force_n(x4, p)) / p.mass_kg,
    )


def rigid_derivative(
    state: RigidState, engine_torque_nm: float, road: MagicFormula, p: VehicleParams
) -> RigidState:
    """Rigid driveline (kr -> infinity, x1 = i x2) keeping the tyre-slip dynamics.

    Adding the engine equation times i/2 to the wheel equation removes the shaft torque:
    (J2 + J1 i^2 / 2) x2' = i Te / 2 - (b1 i^2 / 2 + b2) x2 - r Fx.
    """
    w, v = state
    i = p.gear_ratio
    fx = traction_force_n(w, v, road, p)
    wheel_torque = 0.5 * i * engine_torque_nm - (0.5 * p.engine_friction_nm_s_rad * i * i
                                                 + p.wheel_friction_nm_s_rad) * w
    return RigidState(
        (wheel_torque - p.wheel_radius_m * fx) / p.rigid_wheel_inertia_kg_m2,
        (2.0 * fx - resistance_force_n(v, p)) / p.mass_kg,
    )


def rigid_shaft_twist_rad(
    state: RigidState, engine_torque_nm: float, wheel_accel_rad_s2: float, p: VehicleParams
) -> float:
    """Shaft twist that carries the rigid model's shaft torque, (i Te - b1 i^2 x2 - J1 i^2 x2') / (2 kr)."""
    i = p.gear_ratio
    t_shaft = 0.5 * i * (engine_torque_nm - p.engine_friction_nm_s_rad * i * state.wheel_speed_rad_s
                         - p.engine_inertia_kg_m2 * i * wheel_accel_rad_s2)
    return t_shaft / p.shaft_stiffness_nm_rad


def flexible_from_rigid(
    state: RigidState, engine_torque_nm: float, road: MagicFormula, p: VehicleParams
) -> DrivelineState:
    """The flexible-model state that moves exactly like the rigid one at this instant:
    x1 = i x2, twist rate 0, twist carrying the rigid shaft torque."""
    accel = rigid_derivative(state, engine_torque_nm, road, p).wheel_speed_rad_s
    return DrivelineState(
        p.gear_ratio * state.wheel_speed_rad_s,
        state.wheel_speed_rad_s,
        rigid_shaft_twist_rad(state, engine_torque_nm, accel, p),
        state.vehicle_speed_m_s,
    )


def _slip_rate_residual(slip: float, vehicle_speed_m_s: float, engine_torque_nm: float, road: MagicFormula,
                        p: VehicleParams) -> float:
    """x2' x4 - x4' x2 of the rigid model at this slip: 0 where the slip stays constant."""
    w = vehicle_speed_m_s / (p.wheel_radius_m * (1.0 - slip))
    dw, dv = rigid_derivative(RigidState(w, vehicle_speed_m_s), engine_torque_nm, road, p)
    return dw * vehicle_speed_m_s - dv * w


def _slip_bracket(road: MagicFormula) -> tuple[float, float]:
    """Where ``quasi_static_state`` looks for the slip: the rising branch, braking and driving."""
    return -0.5 * road.peak_slip(), road.peak_slip()


def quasi_static_torque_range_nm(vehicle_speed_m_s: float, road: MagicFormula, p: VehicleParams) -> tuple[float, float]:
    """The constant torques that have a quasi-static equilibrium at ``vehicle_speed_m_s``
    (``quasi_static_state``), as (lowest, highest) [Nm].

    The residual is affine in the torque with the same slope at every slip (the torque enters
    x2' only, as i / (2 J) times x4), so its root at each end of the slip bracket is exact: the
    torques in between are the ones whose slip lies in the bracket.  Below
    ``MIN_ROLLING_SPEED_M_S`` the held slip denominator shrinks the slip the tyre sees, and
    with it this range.
    """
    per_nm = 0.5 * p.gear_ratio * vehicle_speed_m_s / p.rigid_wheel_inertia_kg_m2
    ends = [-_slip_rate_residual(slip, vehicle_speed_m_s, 0.0, road, p) / per_nm for slip in _slip_bracket(road)]
    return min(ends), max(ends)


def quasi_static_state(
    vehicle_speed_m_s: float, engine_torque_nm: float, road: MagicFormula, p: VehicleParams
) -> DrivelineState:
    """Quasi-static equilibrium at ``vehicle_speed_m_s`` under a constant torque.

    While the car accelerates there is no x' = 0 point; instead the slip ratio and the
    shaft twist are constant: x1 = i x2, x3' = 0, and s' = 0, i.e. x2' x4 = x4' x2 in the
    rigid model.  Solved for the slip by bisection on the rising branch of the tyre curve.
    """
    r = p.wheel_radius_m

    def slip_rate_residual(slip: float) -> float:
        return _slip_rate_residual(slip, vehicle_speed_m_s, engine_torque_nm, road, p)

    lo, hi = _slip_bracket(road)
    f_lo, f_hi = slip_rate_residual(lo), slip_rate_residual(hi)
    if f_lo * f_hi > 0.0:
        low_nm, high_nm = quasi_static_torque_range_nm(vehicle_speed_m_s, road, p)
        raise ValueError(
            f"no quasi-static slip for {engine_torque_nm} Nm at {vehicle_speed_m_s} m/s on this road "
            f"(it carries {low_nm:.1f} to {high_nm:.1f} Nm at this speed)"
        )
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        f_mid = slip_rate_residual(mid)
        if (f_mid > 0.0) == (f_lo > 0.0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    slip = 0.5 * (lo + hi)
    w = vehicle_speed_m_s / (r * (1.0 - slip))
    return flexible_from_rigid(RigidState(w, vehicle_speed_m_s), engine_torque_nm, road, p)


def longitudinal_accel_m_s2(state: DrivelineState, road: MagicFormula, p: VehicleParams) -> float:
    """x4': the vehicle's longitudinal acceleration (what the occupants feel as shuffle)."""
    fx = traction_force_n(state.wheel_speed_rad_s, state.vehicle_speed_m_s, road, p)
    return (2.0 * fx - resistance_force_n(state.vehicle_speed_m_s, p)) / p.mass_kg


def rk4_step(state, torques_nm: tuple[float, float, float], road: MagicFormula, p: VehicleParams,
             dt_s: float, rhs):
    """One classical Runge-Kutta step of ``rhs`` (``derivative`` or ``rigid_derivative``).

    ``torques_nm`` is the engine torque at the start, middle and end of the step, so that a
    torque that varies in time is sampled where RK4 evaluates the right-hand side.
    """
    cls = type(state)
    t_start, t_mid, t_end = torques_nm
    h = dt_s
    k1 = rhs(state, t_start, road, p)
    k2 = rhs(cls(*[x + 0.5 * h * k for x, k in zip(state, k1)]), t_mid, road, p)
    k3 = rhs(cls(*[x + 0.5 * h * k for x, k in zip(state, k2)]), t_mid, road, p)
    k4 = rhs(cls(*[x + h * k for x, k in zip(state, k3)]), t_end, road, p)
    return cls(*[x + h / 6.0 * (a + 2.0 * b + 2.0 * c + d)
                 for x, a, b, c, d in zip(state, k1, k2, k3, k4)])
