"""The plant: fixed-step RK4 against a stiff reference solver on the whole `paper` scenario,
sign conventions, the quasi-static start, and the rigid-driveline twin."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from antishuffle.physics.driveline import (
    DrivelineState,
    RigidState,
    derivative,
    flexible_from_rigid,
    quasi_static_state,
    quasi_static_torque_range_nm,
    rigid_derivative,
    slip_ratio,
    traction_force_n,
)
from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import compute_metrics
from ecu.linearize import jacobian
from plant_sim.plant import Plant
from plant_sim.scenario import MAX_PLANT_STEP_S, DemandEvent, DemandProfile

RK4_VS_RADAU_REL_TOL = 1e-6


@pytest.fixture(scope="module")
def open_loop(scenario) -> tuple[np.ndarray, np.ndarray]:
    """The plant stepped over the whole scenario with no compensation: (t, states)."""
    plant = Plant(scenario)
    n = round(scenario.duration_s / scenario.plant_step_s)
    states = np.empty((n + 1, 4))
    states[0] = plant.state
    for k in range(n):
        plant.step(0.0)
        states[k + 1] = plant.state
    return np.arange(n + 1) * scenario.plant_step_s, states


def _breakpoints(scenario) -> list[float]:
    """Where the right-hand side is not smooth: demand steps and the ends of ramps (the
    raised cosine's second derivative jumps there), and road changes."""
    points = {0.0, scenario.duration_s, *scenario.schedule.starts}
    for event in scenario.demand.events:
        points.update((event.at_s, event.at_s + event.duration_s))
    return sorted(t for t in points if 0.0 <= t <= scenario.duration_s)


def _radau_reference(scenario, t_eval: np.ndarray, x_start: np.ndarray, rtol: float) -> np.ndarray:
    """solve_ivp(Radau) piece by piece between the breakpoints, with the plant's own demand
    function and road schedule.  Inside a piece the demand is read at a time clamped into the
    open interval, so a step at a piece's end is never seen early.  The Newton matrix uses the
    analytic Jacobian of eq. 1 (it affects only the iteration, not the accuracy)."""
    p = scenario.params
    out = np.empty((t_eval.size, 4))
    out[0] = x_start
    x = np.array(x_start, dtype=float)
    points = _breakpoints(scenario)
    for a, b in zip(points[:-1], points[1:]):
        tyre = scenario.roads[scenario.schedule.road_ids[scenario.schedule.index_at(0.5 * (a + b), 0.0)]].tyre
        inner = (b - a) * 1e-9

        def rhs(t, y, a=a, b=b, tyre=tyre, inner=inner):
            torque = scenario.demand.torque_nm(min(max(t, a + inner), b - inner))
            return np.array(derivative(DrivelineState(*y), torque, tyre, p))

        def jac(t, y, tyre=tyre):
            s = slip_ratio(y[1], y[3], p.wheel_radius_m)
            return jacobian(y[1], y[3], tyre.slope(s), p)

        idx = np.flatnonzero((t_eval >= a - 1e-12) & (t_eval <= b + 1e-12))
        sol = solve_ivp(rhs, (a, b), x, method="Radau", t_eval=t_eval[idx], jac=jac,
                        rtol=rtol, atol=1e-2 * rtol * np.abs(x))
        assert sol.success, sol.message
        out[idx] = sol.y.T
        x = sol.y[:, -1]
    return out


def test_rk4_matches_a_stiff_reference_on_the_paper_scenario(scenario, open_loop):
    t, rk4 = open_loop
    reference = _radau_reference(scenario, t, rk4[0], rtol=1e-10)
    per_state = np.abs(rk4 - reference).max(axis=0) / np.abs(reference).max(axis=0)
    print("RK4 vs Radau, max error / max |state|: "
          + ", ".join(f"{name} {e:.1e}" for name, e in zip(DrivelineState._fields, per_state)))
    assert per_state.max() < RK4_VS_RADAU_REL_TOL


def test_demand_step_on_a_step_boundary_acts_from_that_step_on(scenario):
    """The tip-in at 0.3 s lies on the plant grid: the step [0.2995, 0.3] is still driven by
    the old torque throughout (its RK4 end sample is the left limit), the next by the new."""
    d = scenario.demand
    assert d.torque_nm(0.3) == 90.0 and d.torque_nm(0.3, left_limit=True) == 15.0
    assert d.torque_nm(0.2999) == d.torque_nm(0.2999, left_limit=True) == 15.0
    # continuous parts have no left limit of their own
    assert d.torque_nm(2.75, left_limit=True) == d.torque_nm(2.75)
    assert d.torque_nm(3.0, left_limit=True) == pytest.approx(15.0, abs=1e-12)
    ramp = DemandProfile(0.0, (DemandEvent(kind="ramp", at_s=1.0, duration_s=1.0, to_nm=10.0),))
    assert ramp.torque_nm(1.0, left_limit=True) == ramp.torque_nm(1.0) == 0.0
    assert ramp.torque_nm(2.0, left_limit=True) == ramp.torque_nm(2.0) == 10.0


def test_slip_is_positive_under_traction(scenario, open_loop):
    p = scenario.params
    _, states = open_loop
    slips = np.array([slip_ratio(x[1], x[3], p.wheel_radius_m) for x in states])
    assert slips.min() > 0.0                          # demand >= 15 Nm throughout
    tyre = scenario.roads["dry"].tyre
    assert traction_force_n(states[0, 1], states[0, 3], tyre, p) > 0.0
    # engine braking: negative torque, the wheel turns slower than the road, the force brakes
    braking = quasi_static_state(10.0, -20.0, tyre, p)
    assert slip_ratio(braking.wheel_speed_rad_s, braking.vehicle_speed_m_s, p.wheel_radius_m) < 0.0
    assert traction_force_n(braking.wheel_speed_rad_s, braking.vehicle_speed_m_s, tyre, p) < 0.0


@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
@pytest.mark.parametrize(("speed", "torque"), [(5.0, 15.0), (5.0, 90.0), (20.0, 60.0)])
def test_quasi_static_state_has_constant_slip_and_no_twist_rate(road_id, speed, torque, scenario):
    p = scenario.params
    tyre = scenario.roads[road_id].tyre
    x = quasi_static_state(speed, torque, tyre, p)
    dx = derivative(x, torque, tyre, p)
    slip = slip_ratio(x.wheel_speed_rad_s, x.vehicle_speed_m_s, p.wheel_radius_m)
    assert x.engine_speed_rad_s == pytest.approx(p.gear_ratio * x.wheel_speed_rad_s, rel=1e-15)
    assert abs(dx.shaft_twist_rad) < 1e-12              # twist rate x3' = x1/i - x2
    # s = 1 - x4 / (r x2): s' = (x4 x2' - x4' x2) / (r x2^2)
    slip_rate = ((x.vehicle_speed_m_s * dx.wheel_speed_rad_s - dx.vehicle_speed_m_s * x.wheel_speed_rad_s)
                 / (p.wheel_radius_m * x.wheel_speed_rad_s ** 2))
    assert abs(slip_rate) < 1e-9 * slip
    assert dx.vehicle_speed_m_s > 0.0                   # it accelerates: no x' = 0 equilibrium
    # twist carries the torque: kr x3 ~ i Te / 2 less the engine inertia's share
    assert 0.0 < p.shaft_stiffness_nm_rad * x.shaft_twist_rad < 0.5 * p.gear_ratio * torque


@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
@pytest.mark.parametrize("speed", [0.01, 5.0])
def test_the_torque_range_is_where_a_quasi_static_state_exists(road_id, speed, scenario):
    """Its ends are exact: a hair inside has a state whose slip is the bracket's end, a hair
    outside has none (the error says the range)."""
    p, tyre = scenario.params, scenario.roads[road_id].tyre
    low_nm, high_nm = quasi_static_torque_range_nm(speed, tyre, p)
    assert low_nm < 0.0 < high_nm
    peak = tyre.peak_slip()
    for torque, bracket_end in ((high_nm * (1 - 1e-9), peak), (low_nm * (1 - 1e-9), -0.5 * peak)):
        x = quasi_static_state(speed, torque, tyre, p)
        assert x.vehicle_speed_m_s / (p.wheel_radius_m * x.wheel_speed_rad_s) == pytest.approx(1.0 - bracket_end,
                                                                                                 abs=1e-6)
    for torque in (high_nm * (1 + 1e-6), low_nm * (1 + 1e-6)):
        with pytest.raises(ValueError, match=f"carries {low_nm:.1f} to {high_nm:.1f} Nm at this speed"):
            quasi_static_state(speed, torque, tyre, p)


def test_quasi_static_start_stays_quasi_static(scenario):
    """No demand change: 0.5 s of plant steps keep the slip and give no twist oscillation."""
    p = scenario.params
    plant = Plant(scenario)
    slip0 = slip_ratio(plant.state.wheel_speed_rad_s, plant.state.vehicle_speed_m_s, p.wheel_radius_m)
    twist0 = plant.state.shaft_twist_rad
    for _ in range(500):                                # 0.25 s, before the tip-in at 0.3 s
        plant.step(0.0)
    slip = slip_ratio(plant.state.wheel_speed_rad_s, plant.state.vehicle_speed_m_s, p.wheel_radius_m)
    assert slip == pytest.approx(slip0, rel=1e-4)      # only the slow drag change moves it
    assert plant.state.shaft_twist_rad == pytest.approx(twist0, rel=1e-4)


@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
def test_flexible_state_from_the_rigid_one_moves_like_it(road_id, scenario):
    """x1 = i x2, and derivative() at flexible_from_rigid gives x1' = i x2', x3' = 0, and the
    rigid model's wheel and vehicle accelerations."""
    p = scenario.params
    tyre = scenario.roads[road_id].tyre
    for w, v, torque in [(20.0, 5.9, 90.0), (40.0, 11.8, 30.0), (30.0, 9.0, -10.0)]:
        rigid = RigidState(w, v)
        x = flexible_from_rigid(rigid, torque, tyre, p)
        assert x.engine_speed_rad_s == p.gear_ratio * x.wheel_speed_rad_s
        dx = derivative(x, torque, tyre, p)
        drigid = rigid_derivative(rigid, torque, tyre, p)
        scale = abs(drigid.wheel_speed_rad_s) + 1.0
        assert dx.engine_speed_rad_s == pytest.approx(p.gear_ratio * dx.wheel_speed_rad_s, abs=1e-10 * scale * p.gear_ratio)
        assert abs(dx.shaft_twist_rad) < 1e-12
        assert dx.wheel_speed_rad_s == pytest.approx(drigid.wheel_speed_rad_s, abs=1e-10 * scale)
        assert dx.vehicle_speed_m_s == pytest.approx(drigid.vehicle_speed_m_s, rel=1e-12)


def test_rigid_twin_stays_locked_to_the_flexible_plant_without_shuffle(scenario):
    """Before the first tip-in nothing excites the shaft: the plant and its rigid reference
    (engine speed = i * wheel speed) agree -- to ~3e-8, the lag of the shaft mode behind the
    slowly rising drag load -- while the tip-in sets them apart by several per cent."""
    plant = Plant(scenario)
    for _ in range(500):
        plant.step(0.0)
    i = scenario.params.gear_ratio
    assert plant.state.wheel_speed_rad_s == pytest.approx(plant.reference.wheel_speed_rad_s, rel=1e-6)
    assert plant.state.vehicle_speed_m_s == pytest.approx(plant.reference.vehicle_speed_m_s, rel=1e-6)
    assert plant.state.engine_speed_rad_s == pytest.approx(i * plant.reference.wheel_speed_rad_s, rel=1e-6)
    for _ in range(300):                                # 0.15 s into the tip-in
        plant.step(0.0)
    assert abs(plant.state.engine_speed_rad_s / (i * plant.reference.wheel_speed_rad_s) - 1.0) > 1e-2


@pytest.mark.slow
def test_the_largest_plant_step_keeps_the_metrics_and_twice_it_does_not(scenario, settings):
    """Why plant_step_s is at most 1 ms (docs/plant-spec.md): RK4 on dry asphalt's fastest
    eigenvalue (about -1440 rad/s at 5 m/s) is stable up to 1.9 ms.  At the bound every
    metric of `paper` is within 0.3 % of a 0.1 ms run; at 2 ms the dry segment's is not."""
    def metrics(step_s: float) -> dict:
        trace = run_closed_loop(dataclasses.replace(scenario, plant_step_s=step_s), settings, "none", noise=False)
        return compute_metrics(trace, settings.regimes)

    reference, at_bound, beyond = metrics(0.0001), metrics(MAX_PLANT_STEP_S), metrics(2 * MAX_PLANT_STEP_S)
    names = ("shuffle_rms", "shuffle_vs_rigid_rms", "residual_vs_rigid_rms", "speed_err_rms", "t90")
    for road, m in reference.items():
        assert all(at_bound[road][k] == pytest.approx(m[k], rel=3e-3) for k in names), (road, at_bound[road], m)
    assert beyond["dry"]["shuffle_vs_rigid_rms"] > 1.05 * reference["dry"]["shuffle_vs_rigid_rms"]
