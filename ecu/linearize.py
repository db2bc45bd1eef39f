"""Linearization of eq. 1 (paper eq. 3, corrected) and its zero-order-hold discretization (eq. 5)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from antishuffle.physics import VehicleParams

N_STATES = 4

# Outputs of eq. 1 used in the LQ cost: engine speed referred to the wheel, wheel speed,
# and their difference (the twist rate).
def output_matrix(p: VehicleParams) -> np.ndarray:
    """C of eq. 1: y = [x1 / i, x2, x1 / i - x2]."""
    i = p.gear_ratio
    return np.array([[1.0 / i, 0.0, 0.0, 0.0],
                     [0.0, 1.0, 0.0, 0.0],
                     [1.0 / i, -1.0, 0.0, 0.0]])


def input_matrix(p: VehicleParams) -> np.ndarray:
    """B of eq. 3: engine torque enters the engine equation only."""
    return np.array([[1.0 / p.engine_inertia_kg_m2], [0.0], [0.0], [0.0]])


def jacobian(
    wheel_speed_rad_s: float, vehicle_speed_m_s: float, friction_slope: float, p: VehicleParams
) -> np.ndarray:
    """A = df/dx of eq. 1 at the operating point (paper eq. 3, signs and the drag term corrected).

    Only the tyre terms depend on the operating point: through the wheel speed x20, the vehicle
    speed x40 and the slope ``friction_slope`` = d mu / d s at the operating slip.  Valid while
    r x20 is above ``MIN_ROLLING_SPEED_M_S`` (where the slip ratio is not held).
    """
    i, r = p.gear_ratio, p.wheel_radius_m
    j1, j2, m = p.engine_inertia_kg_m2, p.wheel_inertia_kg_m2, p.mass_kg
    kr, cr = p.shaft_stiffness_nm_rad, p.shaft_damping_nm_s_rad
    x20, x40, dmu = wheel_speed_rad_s, vehicle_speed_m_s, friction_slope
    fz = p.normal_load_n
    # ds/dx2 = x4 / (r x2^2), ds/dx4 = -1 / (r x2)
    ds_dw = x40 / (r * x20 * x20)
    ds_dv = -1.0 / (r * x20)
    drag_dv = p.drag_coefficient * p.frontal_area_m2 * p.air_density_kg_m3 * abs(x40) / m
    return np.array([
        [-(2.0 * cr + i * i * p.engine_friction_nm_s_rad) / (j1 * i * i), 2.0 * cr / (j1 * i),
         -2.0 * kr / (j1 * i), 0.0],
        [cr / (j2 * i), -(cr + p.wheel_friction_nm_s_rad) / j2 - r * fz * dmu * ds_dw / j2,
         kr / j2, -r * fz * dmu * ds_dv / j2],
        [1.0 / i, -1.0, 0.0, 0.0],
        [0.0, 2.0 * fz * dmu * ds_dw / m, 0.0,
         2.0 * fz * dmu * ds_dv / m - drag_dv - p.rolling_coeff_per_speed],
    ])


def zero_order_hold(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ad = expm(A Ts), Bd = Gamma B, Gamma = int_0^Ts expm(A t) dt (eq. 5, without inverting A).

    One exponential of the augmented matrix [[A, I], [0, 0]] Ts gives Ad (top left) and Gamma
    (top right).  Gamma also carries the drift of a moving operating point: over one period,
    x(k+1) - x0 = Ad (x(k) - x0) + Bd du + Gamma f(x0, u0).
    """
    n = a.shape[0]
    aug = np.zeros((2 * n, 2 * n))
    aug[:n, :n] = a * dt_s
    aug[:n, n:] = np.eye(n) * dt_s
    phi = expm(aug)
    ad = phi[:n, :n]
    gamma = phi[:n, n:]
    return ad, gamma @ b, gamma
