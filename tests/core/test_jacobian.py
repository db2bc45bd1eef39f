"""The linearization of eq. 1 (paper eq. 3, corrected) against finite differences of the plant.

Error measure, per entry: a non-zero entry A_ij is compared relative to itself,
|A_fd_ij - A_ij| / |A_ij|.  That is unit-free (rows and columns of A carry different units,
and entries of one column differ by six orders of magnitude: the tyre terms of x2' are
~1e3 1/s, those of x4' ~1 m/s per rad/s), and stricter than any column- or matrix-scaled
norm.  A structural zero of A (e.g. x3 in the x4' equation) must come out of the
finite differences as zero to within 1e-5 of its column's largest entry: that column's
scale is the only one the zero can be measured against.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from antishuffle.physics.driveline import DrivelineState, derivative, slip_ratio
from ecu.linearize import input_matrix, jacobian

REL_TOL = 1e-5
SPEEDS_M_S = (5.0, 15.0, 30.0)
PEAK_FRACTIONS = (0.1, 0.5, 0.9)   # operating slip as a fraction of the road's peak slip


def _operating_point(tyre, v: float, fraction: float, p) -> DrivelineState:
    slip = fraction * tyre.peak_slip()
    w = v / (p.wheel_radius_m * (1.0 - slip))
    # x1 and x3 enter eq. 1 linearly; any plausible values do
    return DrivelineState(1.002 * p.gear_ratio * w, w, 0.015, v)


def _central_differences(x: DrivelineState, torque_nm: float, tyre, p) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    steps = 1e-6 * np.maximum(np.abs(x), 1.0)
    a = np.empty((4, 4))
    for j in range(4):
        up, down = x.copy(), x.copy()
        up[j] += steps[j]
        down[j] -= steps[j]
        a[:, j] = (np.asarray(derivative(DrivelineState(*up), torque_nm, tyre, p))
                   - np.asarray(derivative(DrivelineState(*down), torque_nm, tyre, p))) / (2 * steps[j])
    dt = 1e-3
    b = (np.asarray(derivative(DrivelineState(*x), torque_nm + dt, tyre, p))
         - np.asarray(derivative(DrivelineState(*x), torque_nm - dt, tyre, p))) / (2 * dt)
    return a, b.reshape(4, 1)


def _entrywise_error(approx: np.ndarray, exact: np.ndarray) -> float:
    """Max relative error of the non-zero entries, and of the zeros against their column scale."""
    nonzero = exact != 0.0
    column_scale = np.abs(exact).max(axis=0, keepdims=True)
    err = np.where(nonzero, np.abs(approx - exact) / np.where(nonzero, np.abs(exact), 1.0),
                   np.abs(approx) / column_scale)
    return float(err.max())


@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
def test_jacobian_matches_central_differences(road_id, tyres, params):
    tyre = tyres[road_id]
    worst = 0.0
    for v, fraction in itertools.product(SPEEDS_M_S, PEAK_FRACTIONS):
        x0 = _operating_point(tyre, v, fraction, params)
        slip = slip_ratio(x0.wheel_speed_rad_s, x0.vehicle_speed_m_s, params.wheel_radius_m)
        assert tyre.slope(slip) > 0.0  # rising branch
        a = jacobian(x0.wheel_speed_rad_s, x0.vehicle_speed_m_s, tyre.slope(slip), params)
        a_fd, b_fd = _central_differences(x0, 60.0, tyre, params)
        err = _entrywise_error(a_fd, a)
        assert err < REL_TOL, f"{road_id} v={v} s={slip:.4f}: max relative error {err:.2e}"
        assert _entrywise_error(b_fd, input_matrix(params)) < REL_TOL
        worst = max(worst, err)
    print(f"{road_id}: worst relative Jacobian error {worst:.2e}")


def test_jacobian_would_see_a_wrong_slope(tyres, params):
    """The measure is sharp enough to catch a model error of 1e-4 in the tyre slope."""
    tyre = tyres["dry"]
    x0 = _operating_point(tyre, 15.0, 0.5, params)
    slip = slip_ratio(x0.wheel_speed_rad_s, x0.vehicle_speed_m_s, params.wheel_radius_m)
    a_fd, _ = _central_differences(x0, 60.0, tyre, params)
    wrong = jacobian(x0.wheel_speed_rad_s, x0.vehicle_speed_m_s, tyre.slope(slip) * (1 + 1e-4), params)
    assert _entrywise_error(a_fd, wrong) > 5 * REL_TOL


@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
def test_tyre_slope_is_the_derivative_of_the_friction(road_id, tyres):
    tyre = tyres[road_id]
    for slip in np.linspace(0.0, 0.95, 20):
        h = 1e-6
        fd = (tyre.friction(slip + h) - tyre.friction(slip - h)) / (2 * h)
        assert fd == pytest.approx(tyre.slope(slip), rel=1e-7, abs=1e-7)
    peak = tyre.peak_slip()
    assert abs(tyre.slope(peak)) < 1e-6
    assert tyre.slope(0.5 * peak) > 0.0 > tyre.slope(min(1.5 * peak, 1.0))


def test_input_matrix_is_torque_into_the_engine_only(params):
    assert np.array_equal(input_matrix(params), np.array([[1.0 / params.engine_inertia_kg_m2], [0.0], [0.0], [0.0]]))
