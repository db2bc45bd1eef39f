"""Compiled twins (numba) of ``driveline.py`` and ``tyre.py``, and the plant's RK4 loop.

The float functions compiled, and the plant's RK4 loop over many steps in one call.

The readable reference is ``antishuffle.physics.driveline`` (pure Python floats).  Every
function here repeats its twin's arithmetic in the same order, so that both give the same
numbers (``tests/core/test_kernels.py`` checks it step by step); only the loop around them
moves into compiled code.  One exception, for speed: the plant's loop (``plant_advance``)
reads the Magic Formula from a table and multiplies by reciprocals instead of dividing
(``plant_derivative``): its trace agrees with the readable plant to 1e-10 of each quantity's
scale, not bit for bit.  Objects become flat float64 arrays:

    params   PARAMS_FIELDS below (VehicleParams plus its two derived loads/inertias)
    tyre     [b, c, d, e] of one MagicFormula
    demand   kinds / at_s / to_nm / duration_s of the scenario's demand events
    consts   everything the plant loop needs from a scenario, in one array (pack_plant)

Compiled with ``cache=True`` (the machine code is kept in ``__pycache__``); call
``ensure_compiled()`` at start-up so that no compilation happens inside a timed loop.
Without numba (``AVAILABLE`` is False) the functions stay plain Python: correct, slow,
and not used by default.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from antishuffle.physics.driveline import MIN_ROLLING_SPEED_M_S
from antishuffle.physics.tyre import MagicFormula
from antishuffle.physics.vehicle import VehicleParams

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this keeps imports working without it
    numba = None

AVAILABLE = numba is not None

# numba keeps its cache next to the module (or in NUMBA_CACHE_DIR); on a read-only install
# (a container's non-root user, a read-only root) "cache=True" would raise "no locator
# available" at import: compile at every start there instead.
_CACHE = bool(os.environ.get("NUMBA_CACHE_DIR")) or os.access(Path(__file__).resolve().parent, os.W_OK)


BACKENDS = ("auto", "fast", "reference")
BACKEND_ENV = "ANTISHUFFLE_BACKEND"   # overrides what "auto" picks, for the whole process


def resolve_backend(backend: str, what: str) -> str:
    """``auto`` -> $ANTISHUFFLE_BACKEND if set, else ``fast`` with numba, else ``reference``;
    ``fast`` without numba raises.  ``what`` ("controller", "plant") names it in errors."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown {what} backend '{backend}' (known: {', '.join(BACKENDS)})")
    if backend == "auto":
        backend = os.environ.get(BACKEND_ENV, "") or ("fast" if AVAILABLE else "reference")
        if backend not in BACKENDS[1:]:
            raise ValueError(f"{BACKEND_ENV}={backend!r}: expected one of {', '.join(BACKENDS[1:])}")
    if backend == "fast" and not AVAILABLE:
        raise ValueError(f"the fast {what} backend needs numba (pip install numba)")
    return backend


def jit(fn):
    """``numba.njit`` with the project's options: on-disk cache where it can be written, IEEE
    division (a division by zero gives inf/nan as in numpy, never an exception inside the
    20 ms step), no GIL."""
    if numba is None:  # pragma: no cover
        return fn
    return numba.njit(cache=_CACHE, error_model="numpy", nogil=True)(fn)


# -- packing -------------------------------------------------------------------------------
PARAMS_FIELDS = ("mass_kg", "drag_coefficient", "frontal_area_m2", "air_density_kg_m3", "rolling_coeff",
                 "rolling_coeff_per_speed", "engine_inertia_kg_m2", "wheel_inertia_kg_m2",
                 "shaft_stiffness_nm_rad", "shaft_damping_nm_s_rad", "gear_ratio", "wheel_radius_m",
                 "engine_friction_nm_s_rad", "wheel_friction_nm_s_rad", "gravity_m_s2",
                 "normal_load_n", "rigid_wheel_inertia_kg_m2", "min_rolling_speed_m_s")
(M, CD, AREA, RHO, CR1, CR2, J1, J2, KR, CR, I, R, B1, B2, G, FZ, J_RIGID, MIN_ROLL) = range(len(PARAMS_FIELDS))

DEMAND_STEP, DEMAND_RAMP, DEMAND_RAISED_COSINE = 0, 1, 2
_DEMAND_KINDS = {"step": DEMAND_STEP, "ramp": DEMAND_RAMP, "raised_cosine": DEMAND_RAISED_COSINE}


def pack_params(p: VehicleParams) -> np.ndarray:
    """VehicleParams as the float64 vector the kernels index with M, CD, ... (derived values
    are computed here, by the same Python properties the reference uses)."""
    values = {name: getattr(p, name) for name in PARAMS_FIELDS[:-1]}
    values["min_rolling_speed_m_s"] = MIN_ROLLING_SPEED_M_S
    return np.array([values[name] for name in PARAMS_FIELDS], dtype=np.float64)


def pack_tyre(tyre: MagicFormula) -> np.ndarray:
    return np.array([tyre.b, tyre.c, tyre.d, tyre.e], dtype=np.float64)


def pack_demand(profile) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A plant_sim.scenario.DemandProfile as (initial, kinds, at_s, to_nm, duration_s)."""
    events = profile.events
    return (float(profile.initial_nm),
            np.array([_DEMAND_KINDS[e.kind] for e in events], dtype=np.int64),
            np.array([e.at_s for e in events], dtype=np.float64),
            np.array([e.to_nm for e in events], dtype=np.float64),
            np.array([e.duration_s for e in events], dtype=np.float64))


# -- tyre and driveline (twins of tyre.py / driveline.py) -----------------------------------
@jit
def friction(tyre, slip):
    bs = tyre[0] * slip
    phi = bs - tyre[3] * (bs - math.atan(bs))
    return tyre[2] * math.sin(tyre[1] * math.atan(phi))


@jit
def friction_slope(tyre, slip):
    b, c, d, e = tyre[0], tyre[1], tyre[2], tyre[3]
    bs = b * slip
    phi = bs - e * (bs - math.atan(bs))
    dphi = b * (1.0 - e) + e * b / (1.0 + bs * bs)
    return d * math.cos(c * math.atan(phi)) * c / (1.0 + phi * phi) * dphi


@jit
def friction_and_slope(tyre, slip):
    """(friction(tyre, slip), friction_slope(tyre, slip)) sharing the two arctangents: the
    same operations, so the same bits as the two calls."""
    b, c, d, e = tyre[0], tyre[1], tyre[2], tyre[3]
    bs = b * slip
    phi = bs - e * (bs - math.atan(bs))
    angle = c * math.atan(phi)
    dphi = b * (1.0 - e) + e * b / (1.0 + bs * bs)
    return d * math.sin(angle), d * math.cos(angle) * c / (1.0 + phi * phi) * dphi


@jit
def slip_ratio(wheel_speed, vehicle_speed, p):
    rolling = p[R] * wheel_speed
    return (rolling - vehicle_speed) / max(rolling, p[MIN_ROLL])


@jit
def resistance_force(v, p):
    drag = 0.5 * p[CD] * p[AREA] * p[RHO] * v * abs(v)
    return drag + p[M] * (p[CR1] + p[CR2] * v)


@jit
def traction_force(wheel_speed, vehicle_speed, tyre, p):
    return p[FZ] * friction(tyre, slip_ratio(wheel_speed, vehicle_speed, p))


@jit
def derivative(x1, x2, x3, x4, torque, tyre, p):
    """Eq. 1: the twin of driveline.derivative, as a 4-tuple."""
    return derivative_at_force(x1, x2, x3, x4, torque, traction_force(x2, x4, tyre, p), p)


@jit
def derivative_at_force(x1, x2, x3, x4, torque, fx, p):
    """Eq. 1 with the traction force Fx of one driven wheel already computed."""
    twist_rate = x1 / p[I] - x2
    t_shaft = p[KR] * x3 + p[CR] * twist_rate
    return ((torque - p[B1] * x1 - 2.0 * t_shaft / p[I]) / p[J1],
            (t_shaft - p[B2] * x2 - p[R] * fx) / p[J2],
            x1 / p[I] - x2,
            (2.0 * fx - resistance_force(x4, p)) / p[M])


@jit
def rigid_derivative(w, v, torque, tyre, p):
    """The twin of driveline.rigid_derivative, as a 2-tuple."""
    return rigid_derivative_at_force(w, v, torque, traction_force(w, v, tyre, p), p)


@jit
def rigid_derivative_at_force(w, v, torque, fx, p):
    """rigid_derivative with the traction force Fx already computed."""
    i = p[I]
    wheel_torque = 0.5 * i * torque - (0.5 * p[B1] * i * i + p[B2]) * w
    return ((wheel_torque - p[R] * fx) / p[J_RIGID],
            (2.0 * fx - resistance_force(v, p)) / p[M])


# -- the plant's tyre: the Magic Formula from a table ----------------------------------------
# The plant's step is latency-bound on the Magic Formula: atan -> atan -> sin in every RK4
# stage of both models.  The plant (the car, not the controller's model of it) reads the
# curve from a table instead: exact values and slopes at FRICTION_TABLE_INTERVALS + 1 knots,
# a cubic Hermite piece between them (error <= h^4 / 384 * max |4th derivative|), the
# formula itself outside the table's slips (tests/core/test_kernels.py bounds the error).
FRICTION_TABLE_INTERVALS = 4096
FRICTION_TABLE_SLIP_MIN = -0.5
FRICTION_TABLE_SLIP_MAX = 0.5
_TABLE_INV_H = FRICTION_TABLE_INTERVALS / (FRICTION_TABLE_SLIP_MAX - FRICTION_TABLE_SLIP_MIN)
_TABLE_SIZE = 4 * FRICTION_TABLE_INTERVALS


def friction_table(tyre: np.ndarray) -> np.ndarray:
    """The cubic Hermite coefficients of one tyre (a pack_tyre vector), four per interval."""
    n = FRICTION_TABLE_INTERVALS
    h = (FRICTION_TABLE_SLIP_MAX - FRICTION_TABLE_SLIP_MIN) / n
    knots = FRICTION_TABLE_SLIP_MIN + h * np.arange(n + 1)
    mu, slope = np.array([friction_and_slope(tyre, s) for s in knots]).T
    f0, f1, d0, d1 = mu[:-1], mu[1:], h * slope[:-1], h * slope[1:]
    return np.stack([f0, d0, 3.0 * (f1 - f0) - 2.0 * d0 - d1, 2.0 * (f0 - f1) + d0 + d1], axis=1).ravel()


@jit
def friction_from_table(table, tyre, slip):
    """friction(tyre, slip) from ``table`` (friction_table(tyre)); the formula off the table."""
    u = (slip - FRICTION_TABLE_SLIP_MIN) * _TABLE_INV_H
    if u >= 0.0 and u < FRICTION_TABLE_INTERVALS:
        k = int(u)
        t = u - k
        j = 4 * k
        return table[j] + t * (table[j + 1] + t * (table[j + 2] + t * table[j + 3]))
    return friction(tyre, slip)


@jit
def plant_derivative(x1, x2, x3, x4, torque, table, tyre, p, inv):
    """derivative() as the plant computes it: Fx from the tyre's table, and the divisions by
    constants as products with their reciprocals ``inv`` (plant_reciprocals): a division's
    latency is three times a product's, and these are on the step's critical path."""
    fx = p[FZ] * friction_from_table(table, tyre, slip_ratio(x2, x4, p))
    inv_i, inv_j1, inv_j2, inv_m, _ = inv
    twist_rate = x1 * inv_i - x2
    t_shaft = p[KR] * x3 + p[CR] * twist_rate
    return ((torque - p[B1] * x1 - 2.0 * t_shaft * inv_i) * inv_j1,
            (t_shaft - p[B2] * x2 - p[R] * fx) * inv_j2,
            twist_rate,
            (2.0 * fx - resistance_force(x4, p)) * inv_m)


@jit
def plant_rigid_derivative(w, v, torque, table, tyre, p, inv):
    """rigid_derivative() as the plant computes it (see plant_derivative)."""
    fx = p[FZ] * friction_from_table(table, tyre, slip_ratio(w, v, p))
    i = p[I]
    wheel_torque = 0.5 * i * torque - (0.5 * p[B1] * i * i + p[B2]) * w
    return ((wheel_torque - p[R] * fx) * inv[4], (2.0 * fx - resistance_force(v, p)) * inv[3])


@jit
def plant_reciprocals(p):
    return 1.0 / p[I], 1.0 / p[J1], 1.0 / p[J2], 1.0 / p[M], 1.0 / p[J_RIGID]


@jit
def flexible_from_rigid(w, v, torque, tyre, p):
    """The twin of driveline.flexible_from_rigid (with rigid_shaft_twist_rad), as a 4-tuple."""
    accel = rigid_derivative(w, v, torque, tyre, p)[0]
    i = p[I]
    t_shaft = 0.5 * i * (torque - p[B1] * i * w - p[J1] * i * accel)
    return (i * w, w, t_shaft / p[KR], v)


# -- scenario (twins of plant_sim.scenario.DemandProfile.torque_nm / RoadSchedule.index_at) --
@jit
def demand_torque(t, left_limit, initial, kinds, at_s, to_nm, duration_s):
    return demand_torque_from(0, t, left_limit, initial, kinds, at_s, to_nm, duration_s)


@jit
def demand_torque_from(first, t, left_limit, initial, kinds, at_s, to_nm, duration_s):
    """demand_torque with the events before ``first`` known to be over at ``t``: the loop
    starts there, with the level those events left (the same operations from there on)."""
    level = initial if first == 0 else to_nm[first - 1]
    for k in range(first, kinds.shape[0]):
        if t < at_s[k] or (left_limit and t == at_s[k]):
            return level
        end = at_s[k] + duration_s[k]
        if t < end:
            fraction = (t - at_s[k]) / duration_s[k]
            if kinds[k] == DEMAND_RAISED_COSINE:
                fraction = 0.5 - 0.5 * math.cos(math.pi * fraction)
            return level + (to_nm[k] - level) * fraction
        level = to_nm[k]
    return level


@jit
def road_index_at(t, distance, starts, by_distance):
    position = distance if by_distance else t
    index = 0
    for k in range(starts.shape[0]):
        if position >= starts[k]:
            index = k
    return index


# -- the plant loop (twin of plant_sim.plant.Plant.step, many steps per call) ---------------
# Plant state vector: x1..x4 of the flexible model, the rigid twin's wheel and vehicle speed,
# the travelled distance.
PLANT_STATE_SIZE = 7
# Rows of a plant record block (plant_sim.trace): the state at the start of each step.
(REC_T, REC_X1, REC_X2, REC_X3, REC_X4, REC_ACCEL, REC_ENGINE_TORQUE, REC_DEMAND, REC_TRUE_SLOPE,
 REC_REF_W, REC_REF_V) = range(11)
RECORD_ROWS = 11
# Layout of the scenario constants (one array: one argument to unbox per call, not seventeen)
#   [h, by_distance, n_roads, n_events, initial_nm, params..., tyres (4 per road segment),
#    segment starts, event kinds, at_s, to_nm, duration_s, friction tables (one per segment)]
_C_HEAD = 5
_N_PARAMS = len(PARAMS_FIELDS)


def pack_plant(scenario) -> np.ndarray:
    """The constants plant_advance needs from a plant_sim.scenario.Scenario, as one array."""
    sc = scenario
    initial, kinds, at_s, to_nm, duration_s = pack_demand(sc.demand)
    tyres = [pack_tyre(sc.roads[road_id].tyre) for road_id in sc.schedule.road_ids]
    head = [sc.plant_step_s, 1.0 if sc.schedule.by_distance else 0.0, len(tyres), kinds.size, initial]
    return np.concatenate([np.array(head, dtype=np.float64), pack_params(sc.params), *tyres,
                           np.array(sc.schedule.starts, dtype=np.float64), kinds.astype(np.float64), at_s,
                           to_nm, duration_s, *[_table_of(t) for t in tyres]])


_TABLES: dict[tuple[float, ...], np.ndarray] = {}


def _table_of(tyre: np.ndarray) -> np.ndarray:
    """friction_table, once per tyre per process (a scenario packs one per road segment)."""
    key = tuple(tyre.tolist())
    if key not in _TABLES:
        _TABLES[key] = friction_table(tyre)
    return _TABLES[key]


@jit
def _plant_views(c):
    n_roads, n_events = int(c[2]), int(c[3])
    o = _C_HEAD
    p = c[o:o + _N_PARAMS]
    o += _N_PARAMS
    tyres = c[o:o + 4 * n_roads]
    o += 4 * n_roads
    starts = c[o:o + n_roads]
    o += n_roads
    kinds = c[o:o + n_events]
    at_s = c[o + n_events:o + 2 * n_events]
    to_nm = c[o + 2 * n_events:o + 3 * n_events]
    duration_s = c[o + 3 * n_events:o + 4 * n_events]
    tables = c[o + 4 * n_events:]
    return c[0], c[1] != 0.0, c[4], p, tyres, starts, kinds, at_s, to_nm, duration_s, tables


@jit
def plant_demand(consts, step_index):
    """The demand u0 at the start of step ``step_index`` (DemandProfile.torque_nm(t), what the
    ECU reads at that instant)."""
    h, by_distance, d_initial, p, tyres, starts, kinds, at_s, to_nm, duration_s, tables = _plant_views(consts)
    return demand_torque(step_index * h, False, d_initial, kinds, at_s, to_nm, duration_s)


@jit
def plant_record_row(x, step_index, compensation, consts, record, road_record, row):
    """What TraceRecorder.plant_row writes: the state now and what acts on it."""
    h, by_distance, d_initial, p, tyres, starts, kinds, at_s, to_nm, duration_s, tables = _plant_views(consts)
    t = step_index * h
    road = road_index_at(t, x[6], starts, by_distance)
    tyre = tyres[4 * road:4 * road + 4]
    table = tables[_TABLE_SIZE * road:_TABLE_SIZE * (road + 1)]
    demand = demand_torque(t, False, d_initial, kinds, at_s, to_nm, duration_s)
    fx = p[FZ] * friction_from_table(table, tyre, slip_ratio(x[1], x[3], p))
    record[REC_T, row] = t
    record[REC_X1, row] = x[0]
    record[REC_X2, row] = x[1]
    record[REC_X3, row] = x[2]
    record[REC_X4, row] = x[3]
    record[REC_ACCEL, row] = (2.0 * fx - resistance_force(x[3], p)) / p[M]
    record[REC_ENGINE_TORQUE, row] = demand + compensation
    record[REC_DEMAND, row] = demand
    record[REC_TRUE_SLOPE, row] = friction_slope(tyre, slip_ratio(x[1], x[3], p))
    record[REC_REF_W, row] = x[4]
    record[REC_REF_V, row] = x[5]
    road_record[row] = road


@jit
def plant_advance(x, step_index, n_steps, compensation, consts, record, road_record, row):
    """Advance the plant ``n_steps`` RK4 steps with the compensation held; returns the new
    step index and the road segment then under the car (RoadSchedule.index_at).  With a non-empty ``record`` the state at the start of every step is written
    to columns ``row``, ``row + 1``, ... (as TraceRecorder.plant_row before each Plant.step).

    The arithmetic of driveline.rk4_step on both models (plant_derivative: the tyre from its
    table), with the stages of the two models interleaved: they are independent chains, and
    the processor overlaps one's latency with the other's."""
    h, by_distance, d_initial, p, tyres, starts, kinds, at_s, to_nm, duration_s, tables = _plant_views(consts)
    recording = record.shape[1] > 0
    inv = plant_reciprocals(p)
    c = compensation
    n_events = kinds.shape[0]
    over = 0     # events over by the start of the step (time only grows: found incrementally)
    for n in range(n_steps):
        k = step_index + n
        t = k * h
        while over < n_events and t >= at_s[over] and t >= at_s[over] + duration_s[over]:
            over += 1
        road = road_index_at(t, x[6], starts, by_distance)
        tyre = tyres[4 * road:4 * road + 4]
        table = tables[_TABLE_SIZE * road:_TABLE_SIZE * (road + 1)]
        t_end = (k + 1) * h
        u0 = demand_torque_from(over, t, False, d_initial, kinds, at_s, to_nm, duration_s)
        um = demand_torque_from(over, t + 0.5 * h, False, d_initial, kinds, at_s, to_nm, duration_s)
        u1 = demand_torque_from(over, t_end, True, d_initial, kinds, at_s, to_nm, duration_s)
        x1, x2, x3, x4, w, v = x[0], x[1], x[2], x[3], x[4], x[5]
        if recording:
            # the record row is the first stage's evaluation: Fx, x4' (the acceleration) and
            # the slope at this slip come with it (plant_record_row computes the same bits)
            slip = slip_ratio(x2, x4, p)
            fx = p[FZ] * friction_from_table(table, tyre, slip)
            slope = friction_slope(tyre, slip)
            a1, a2, a3, a4 = derivative_at_force(x1, x2, x3, x4, u0 + c, fx, p)
            col = row + n
            record[REC_T, col] = t
            record[REC_X1, col] = x1
            record[REC_X2, col] = x2
            record[REC_X3, col] = x3
            record[REC_X4, col] = x4
            record[REC_ACCEL, col] = a4
            record[REC_ENGINE_TORQUE, col] = u0 + c
            record[REC_DEMAND, col] = u0
            record[REC_TRUE_SLOPE, col] = slope
            record[REC_REF_W, col] = w
            record[REC_REF_V, col] = v
            road_record[col] = road
        else:
            a1, a2, a3, a4 = plant_derivative(x1, x2, x3, x4, u0 + c, table, tyre, p, inv)
        ra1, ra2 = plant_rigid_derivative(w, v, u0, table, tyre, p, inv)
        b1, b2, b3, b4 = plant_derivative(x1 + 0.5 * h * a1, x2 + 0.5 * h * a2, x3 + 0.5 * h * a3,
                                    x4 + 0.5 * h * a4, um + c, table, tyre, p, inv)
        rb1, rb2 = plant_rigid_derivative(w + 0.5 * h * ra1, v + 0.5 * h * ra2, um, table, tyre, p, inv)
        c1, c2, c3, c4 = plant_derivative(x1 + 0.5 * h * b1, x2 + 0.5 * h * b2, x3 + 0.5 * h * b3,
                                    x4 + 0.5 * h * b4, um + c, table, tyre, p, inv)
        rc1, rc2 = plant_rigid_derivative(w + 0.5 * h * rb1, v + 0.5 * h * rb2, um, table, tyre, p, inv)
        d1, d2, d3, d4 = plant_derivative(x1 + h * c1, x2 + h * c2, x3 + h * c3, x4 + h * c4, u1 + c, table, tyre, p, inv)
        rd1, rd2 = plant_rigid_derivative(w + h * rc1, v + h * rc2, u1, table, tyre, p, inv)
        x4_next = x4 + h / 6.0 * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
        x[0] = x1 + h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        x[1] = x2 + h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        x[2] = x3 + h / 6.0 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
        x[3] = x4_next
        x[4] = w + h / 6.0 * (ra1 + 2.0 * rb1 + 2.0 * rc1 + rd1)
        x[5] = v + h / 6.0 * (ra2 + 2.0 * rb2 + 2.0 * rc2 + rd2)
        x[6] += 0.5 * h * (x4 + x4_next)
    end = step_index + n_steps
    return end, road_index_at(end * h, x[6], starts, by_distance)


_EMPTY_RECORD = np.zeros((RECORD_ROWS, 0))
_EMPTY_ROADS = np.zeros(0, dtype=np.int32)
_compiled_s: float | None = None


def ensure_compiled() -> float:
    """Compile (or load from the on-disk cache) the plant kernels once per process; returns
    the seconds it took the first time (0 afterwards, and without numba)."""
    global _compiled_s
    if _compiled_s is not None or not AVAILABLE:
        return 0.0
    t0 = time.perf_counter()
    p = pack_params(VehicleParams())
    tyre = np.array([10.0, 1.9, 1.0, 0.97])
    consts = np.concatenate([np.array([5e-4, 0.0, 1.0, 1.0, 15.0]), p, tyre, np.zeros(1), np.zeros(1),
                             np.ones(3), _table_of(tyre)])
    x = np.array([50.0, 20.0, 0.01, 5.8, 20.0, 5.8, 0.0])
    record = np.zeros((RECORD_ROWS, 1))
    roads = np.zeros(1, dtype=np.int32)
    plant_advance(x, 0, 1, 0.0, consts, record, roads, 0)
    plant_advance(x, 1, 1, 0.0, consts, _EMPTY_RECORD, _EMPTY_ROADS, 0)
    plant_record_row(x, 2, 0.0, consts, record, roads, 0)
    _compiled_s = time.perf_counter() - t0
    return _compiled_s
