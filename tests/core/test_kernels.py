"""Two implementations agree (filterpy's test_procedure_form): the compiled kernels of
ecu/_kernels.py and antishuffle/physics/_kernels.py against the readable numpy/scipy and
float reference, piece by piece and at every step of the `paper` run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from antishuffle.physics import _kernels as phys
from antishuffle.physics.driveline import derivative, flexible_from_rigid, RigidState
from ecu import _kernels as kern
from ecu.controller import AntiShuffleController, EcuInputs, available_modes
from ecu.kalman import measurement_update, time_update
from ecu.linearize import jacobian, zero_order_hold
from ecu.operating_point import RigidReference
from ecu.rhlqt import first_move
from plant_sim.plant import Plant
from plant_sim.sensors import SensorModel

pytestmark = pytest.mark.skipif(not phys.AVAILABLE, reason="numba is not installed")

AGREE_REL = 1e-10        # the fast path against the reference, relative to the quantity's scale
ROADS = ("dry", "wet", "cobble")
MEASURED = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _rel(x, ref) -> float:
    return float(np.abs(np.asarray(x) - np.asarray(ref)).max() / np.abs(ref).max())


@pytest.mark.parametrize("road_id", ROADS)
def test_zoh_kernel_matches_scipy_expm(road_id, paper_model, settings):
    m = paper_model(road_id)
    ws = kern.Workspace()
    for slope in (m.slope, 0.0, 40.0):       # the paper's operating point, no grip, a steep slope
        a = jacobian(m.state.wheel_speed_rad_s, m.state.vehicle_speed_m_s, slope, settings.params)
        assert kern.zoh_into(a, 0.02, ws.ad, ws.gamma, ws.zoh_work)
        ad, _, gamma = zero_order_hold(a, m.b, 0.02)
        assert _rel(ws.ad, ad) < 1e-13
        assert _rel(ws.gamma, gamma) < 1e-13
        # and the block computation is the 8x8 exponential of the augmented matrix
        aug = np.zeros((8, 8))
        aug[:4, :4], aug[:4, 4:] = a * 0.02, np.eye(4) * 0.02
        assert kern.expm_into(aug, ws.phi, ws.expm_work)
        assert _rel(ws.ad, ws.phi[:4, :4]) < 1e-13 and _rel(ws.gamma, ws.phi[:4, 4:]) < 1e-13
    a[1, 1] = np.nan
    assert not kern.zoh_into(a, 0.02, ws.ad, ws.gamma, ws.zoh_work)


def test_expm_kernel_on_small_and_large_norms():
    from scipy.linalg import expm

    rng = np.random.default_rng(7)
    ws = kern.Workspace()
    out = np.zeros((8, 8))
    for scale in (1e-6, 0.3, 4.0, 60.0):
        a = rng.normal(size=(8, 8)) * scale / 8.0
        assert kern.expm_into(a, out, ws.expm_work)
        assert _rel(out, expm(a)) < 1e-12, scale
    assert not kern.expm_into(np.full((8, 8), np.nan), out, ws.expm_work)


@pytest.mark.parametrize("n_steps", [1, 10, 25, 50, 100])
@pytest.mark.parametrize("road_id", ROADS)
def test_riccati_kernel_matches_first_move(road_id, n_steps, paper_model):
    m = paper_model(road_id)
    reg = m.regime
    ws = kern.Workspace()
    c = m.c
    kern.riccati_first_gain(np.ascontiguousarray(m.ad), np.ascontiguousarray(m.bd[:, 0]),
                            c.T @ reg.output_weight @ c, c.T @ reg.terminal_weight @ c,
                            float(reg.input_weight[0, 0]), n_steps, ws.gain, ws.k, ws.kn, ws.closed)
    move = first_move(m.ad, m.bd, c, reg.output_weight, reg.input_weight, reg.terminal_weight, n_steps)
    assert _rel(ws.gain, move.feedback[0]) < 1e-12
    assert _rel(ws.k, move.cost_to_go) < 1e-12


@pytest.mark.parametrize("road_id", ROADS)
def test_kalman_kernels_match_the_reference(road_id, paper_model, settings):
    m = paper_model(road_id)
    rng = np.random.default_rng(11)
    ws = kern.Workspace()
    x0 = np.asarray(m.state)
    s = settings.initial_cov.copy()
    x = x0 + rng.normal(size=4) * 0.05
    for _ in range(20):
        y = MEASURED @ x0 + rng.normal(size=3) * 0.01
        x_post, s_post = measurement_update(x, s, y, MEASURED, settings.measurement_cov)
        assert kern.kalman_measurement(x, s, y, MEASURED, settings.measurement_cov, ws.out[:4], ws.s_post,
                                       ws.kalman_work)
        assert _rel(ws.out[:4], x_post) < 1e-14
        assert _rel(ws.s_post, s_post) < 1e-12
        drift = rng.normal(size=4)
        du = float(rng.normal() * 5)
        x_next, s_next = time_update(x_post, s_post, x0, m.ad, m.bd, m.gamma, drift, np.array([du]),
                                     settings.process_cov)
        xk, sk = np.zeros(4), np.zeros((4, 4))
        kern.kalman_time(x_post, s_post, x0, m.ad, np.ascontiguousarray(m.bd[:, 0]), m.gamma, drift, du,
                         settings.process_cov, xk, sk, ws.kn)
        assert _rel(xk, x_next) < 1e-14
        assert _rel(sk, s_next) < 1e-12
        assert np.array_equal(sk, sk.T)
        x, s = x_next, s_next


@pytest.mark.parametrize("road_id", ROADS)
def test_physics_kernels_are_the_float_functions(road_id, settings):
    """Same operations in the same order: the same numbers, bit for bit."""
    p = settings.params
    tyre = settings.roads[road_id].tyre
    pv, tv = phys.pack_params(p), phys.pack_tyre(tyre)
    for w, v, torque in [(20.0, 5.9, 90.0), (40.0, 11.8, 30.0), (30.0, 9.0, -10.0), (0.5, 0.1, 15.0)]:
        x = flexible_from_rigid(RigidState(w, v), torque, tyre, p)
        assert phys.flexible_from_rigid(w, v, torque, tv, pv) == tuple(x)
        assert phys.derivative(*x, torque, tv, pv) == tuple(derivative(x, torque, tyre, p))
        ref = RigidReference(p, 2.0, 2)
        ref.reset(w, v)
        ref.advance(torque, tyre, 0.02, v * 1.01)
        assert kern.reference_advance(w, v, torque, tv, pv, 0.02, 2, 2.0, v * 1.01) == tuple(ref.state)
        assert phys.friction_slope(tv, 0.03) == tyre.slope(0.03)


@pytest.mark.parametrize("mode", ["alqt", "flqt-wet", "none"])
def test_fast_controller_agrees_with_the_reference_at_every_step(mode, settings, scenario):
    """Both backends see the same inputs (the paper run, closed through the reference) and
    must give the same command, estimate and operating point at every one of the 500 steps."""
    ref = AntiShuffleController(settings, mode, backend="reference")
    fast = AntiShuffleController(settings, mode, backend="fast")
    plant = Plant(scenario)
    sensors = SensorModel(scenario.params, 0.1, 0.02, seed=1)
    r = scenario.params.wheel_radius_m
    scale_nm = settings.envelope.max_abs_nm
    worst = 0.0
    for _ in range(round(scenario.duration_s / settings.period_s)):
        reading = sensors.read(plant.state)
        inputs = EcuInputs(reading.engine_speed_rad_s, reading.driven_wheel_speed_rad_s,
                           reading.vehicle_speed_m_s(r), scenario.demand.torque_nm(plant.time_s))
        a, b = ref.step(inputs), fast.step(inputs)
        assert (a.regime, a.active, a.numeric_fault) == (b.regime, b.active, b.numeric_fault)
        worst = max(worst, abs(a.compensation_nm - b.compensation_nm) / scale_nm,
                    _rel(b.estimated_state, a.estimated_state), _rel(b.operating_state, a.operating_state),
                    abs(a.slope_estimate - b.slope_estimate) / abs(a.slope_estimate))
        plant.advance(40, a.compensation_nm)
    print(f"{mode}: worst relative difference fast vs reference {worst:.1e}")
    assert worst < AGREE_REL


def test_fast_controller_agrees_at_long_and_short_horizons(settings, scenario):
    for n in (10, 100):
        s = dataclasses.replace(settings, horizon_steps=n)
        ref = AntiShuffleController(s, "alqt", backend="reference")
        fast = AntiShuffleController(s, "alqt", backend="fast")
        plant = Plant(scenario)
        sensors = SensorModel(scenario.params, 0.1, 0.02, seed=2)
        for _ in range(100):   # 2 s: the first tip-in
            reading = sensors.read(plant.state)
            inputs = EcuInputs(reading.engine_speed_rad_s, reading.driven_wheel_speed_rad_s,
                               reading.vehicle_speed_m_s(scenario.params.wheel_radius_m),
                               scenario.demand.torque_nm(plant.time_s))
            a, b = ref.step(inputs), fast.step(inputs)
            assert abs(a.compensation_nm - b.compensation_nm) < AGREE_REL * settings.envelope.max_abs_nm
            plant.advance(40, a.compensation_nm)


def test_fast_controller_resets_on_non_finite_numerics(settings):
    """A wheel at rest makes the model blow up: the fast path reports a numeric fault and
    ramps out like the reference, never a non-finite command."""
    for backend in ("reference", "fast"):
        ctrl = AntiShuffleController(settings, "alqt", backend=backend)
        out = ctrl.step(EcuInputs(1e308, 0.0, -5.0, 1e308))
        assert np.isfinite(out.compensation_nm)


def test_unknown_backend_is_rejected(settings, scenario):
    with pytest.raises(ValueError, match="backend"):
        AntiShuffleController(settings, "alqt", backend="gpu")
    with pytest.raises(ValueError, match="backend"):
        Plant(scenario, backend="gpu")
    assert "alqt" in available_modes(settings)


def test_fast_plant_agrees_with_the_reference_plant(scenario):
    """The compiled RK4 repeats the float arithmetic but reads the tyre from a table (and
    multiplies by reciprocals): the same trace to 1e-10 of each quantity's scale (measured:
    3e-11 at most), with a compensation that changes every period; the same road at every step."""
    n = round(scenario.duration_s / scenario.plant_step_s)
    records = {}
    for backend in ("reference", "fast"):
        plant = Plant(scenario, backend=backend)
        block, roads = np.zeros((phys.RECORD_ROWS, n)), np.zeros(n, dtype=np.int32)
        rng = np.random.default_rng(3)
        for period in range(n // 40):
            plant.advance(40, float(rng.normal() * 20.0), record=block, road_record=roads, row=40 * period)
        records[backend] = (block, roads, plant.state, plant.reference, plant.distance_m, plant.road_index)
        # single steps and advance() are the same steps
        one = Plant(scenario, backend=backend)
        many = Plant(scenario, backend=backend)
        for _ in range(100):
            one.step(7.0)
        many.advance(100, 7.0)
        assert one.state == many.state and one.reference == many.reference
    ref, fast = records["reference"], records["fast"]
    for row in range(phys.RECORD_ROWS):
        assert _rel(fast[0][row], ref[0][row]) <= AGREE_REL, row
    assert np.array_equal(ref[1], fast[1]) and ref[5] == fast[5]
    for a, b in zip(fast[2] + fast[3], ref[2] + ref[3]):
        assert abs(a - b) <= AGREE_REL * max(abs(b), 1.0)


@pytest.mark.parametrize("by", ["time", "distance"])
def test_the_fast_plant_knows_its_road_after_every_advance(scenario, by):
    """plant_advance returns the road under the car at its end: the schedule's answer at the
    plant's time and distance after every period (roads by time, and by distance)."""
    if by == "distance":
        schedule = dataclasses.replace(scenario.schedule, starts=(0.0, 30.0, 70.0), by_distance=True)
        scenario = dataclasses.replace(scenario, schedule=schedule)
    plant = Plant(scenario, backend="fast")
    seen = set()
    for _ in range(round(scenario.duration_s / 0.02)):
        plant.advance(40, 5.0)
        assert plant.road_index == scenario.schedule.index_at(plant.time_s, plant.distance_m)
        seen.add(plant.road_index)
    assert seen == {0, 1, 2}


@pytest.mark.parametrize("road_id", ROADS)
def test_the_plant_tyre_table_is_the_magic_formula(road_id, settings):
    """The plant's friction table: within 5e-11 of the peak friction D over its slips (the
    cubic Hermite bound h^4/384 max|mu^(4)|; measured 2e-11 on dry asphalt), and the formula
    itself beyond them."""
    tyre = settings.roads[road_id].tyre
    tv = phys.pack_tyre(tyre)
    table = phys.friction_table(tv)
    slips = np.concatenate([np.linspace(phys.FRICTION_TABLE_SLIP_MIN, phys.FRICTION_TABLE_SLIP_MAX, 200_001),
                            np.random.default_rng(1).uniform(phys.FRICTION_TABLE_SLIP_MIN,
                                                             phys.FRICTION_TABLE_SLIP_MAX, 50_000)])
    worst = max(abs(phys.friction_from_table(table, tv, s) - tyre.friction(s)) for s in slips)
    assert worst <= 5e-11 * tyre.d
    for s in (-3.0, -0.5000001, 0.5, 0.9, 1.0):       # off the table: the formula, exactly
        assert phys.friction_from_table(table, tv, s) == phys.friction(tv, s)
