"""Online calibration: the parameter table, validation, and the hand-over to the 50 Hz task.

No Zenoh and no file output here (``ecu/calibration/service.py`` is the Zenoh side,
``antishuffle/apps/calib.py`` the command line), so all of it is tested directly.

The calibration state is a ``CalibrationSet``: the ECU's configuration *document* (the TOML
tree of ``config/ecu.toml`` as plain data, the same format the ECU loads at start) and the
``EcuSettings`` built from it.  A parameter is named by a key below ``antishuffle/ecu/params``:

    regimes/<name>/F, Q          3x3 weights on e (eq. 8), a diagonal [a, b, c] or a full matrix
    regimes/<name>/R             weight on the compensation torque
    regimes/<name>/min_slope     the Table I switch threshold of that regime
    switch/hysteresis, switch/dwell_s
    controller/horizon_steps     N
    rls/forgetting, rls/max_covariance, rls/min_slip, rls/min_wheel_speed_rad_s, rls/slope_bounds
    kalman/measurement_sigma/*   V, as standard deviations (V = diag(sigma^2)), like ecu.toml
    kalman/process_sigma/*       W per period, likewise
    envelope/max_abs_nm, envelope/max_rate_nm_s

A write is validated in this order, and the first failure rejects all of it:

1. every key is in the table (other settings, e.g. the vehicle model, need a restart);
2. every value has the parameter's type and shape (JSON ``true`` or ``"0.4"`` is not a number;
   ``25.0`` is not an integer);
3. every value lies within the parameter's *calibration limits*, inclusive: what may change
   while the car drives, tighter than the start-up schema (e.g. N <= 100: the step's cost
   grows with N, about 5 ms at 100 and the whole 20 ms period at 500 on this machine);
4. the whole document then passes the schema the ECU loads at start (``ecu.config.EcuConfig``:
   Q and F symmetric positive semidefinite, R > 0, distinct thresholds, ordered slope bounds,
   max_covariance >= initial_covariance, ...).

``CalibrationExchange`` carries a validated set from the calibration thread to the control
task: ``submit`` (calibration thread) validates and stages, ``take_update`` (control task, at
the start of a cycle) hands over everything staged since the last cycle as one set, which the
task swaps in whole (``recalibrated``), then reports with ``applied``.  A cycle
therefore runs entirely on one parameter set.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from antishuffle.config.loader import ConfigError, read_toml, validate_model
from ecu.config import EcuConfig, EcuSettings
from ecu.regimes import Regime

# Parameter kinds: how a value must look in JSON.
NUMBER = "number"      # a finite JSON number
INTEGER = "integer"    # a JSON number without fraction
WEIGHT = "weight3"     # [a, b, c] (a diagonal) or [[..], [..], [..]] (3x3); limits bound |entry|
BOUNDS = "bounds"      # [low, high]

WEIGHT_UNIT = "1/(rad/s)^2"   # F and Q weigh e = [engine speed / i, wheel speed, their difference]
_KEY_CHARS_FORBIDDEN = set("/*$?#@ ")


class CalibrationError(ValueError):
    """A write that is refused: ``key`` names the parameter (empty for the whole write)."""

    def __init__(self, key: str, reason: str) -> None:
        self.key = key
        self.reason = reason
        super().__init__(f"{key}: {reason}" if key else reason)


@dataclass(frozen=True, slots=True)
class Parameter:
    key: str                          # below antishuffle/ecu/params, e.g. "regimes/wet/R"
    path: tuple[str | int, ...]       # where it sits in the document: ("regimes", 1, "R")
    kind: str
    unit: str                         # SI; "1" = dimensionless
    low: float                        # calibration limits, inclusive
    high: float
    description: str

    def describe(self, value: Any) -> dict[str, Any]:
        """The JSON answer for this parameter holding ``value``."""
        return {"key": self.key, "value": value, "unit": self.unit, "kind": self.kind,
                "limits": [self.low, self.high], "description": self.description}


# key, document path, kind, unit, low, high, description
_STATIC: tuple[tuple[str, tuple[str, ...], str, str, float, float, str], ...] = (
    ("controller/horizon_steps", ("controller", "horizon_steps"), INTEGER, "steps", 1, 100,
     "N, the receding horizon (eq. 9-11); the step's compute time grows with N"),
    ("switch/hysteresis", ("switch", "hysteresis"), NUMBER, "1", 0.0, 0.45,
     "relative band around every switch threshold"),
    ("switch/dwell_s", ("switch", "dwell_s"), NUMBER, "s", 0.0, 2.0,
     "time a new regime must persist before it takes over"),
    ("rls/forgetting", ("rls", "forgetting"), NUMBER, "1", 0.5, 1.0, "lambda of eq. 17-18"),
    ("rls/max_covariance", ("rls", "max_covariance"), NUMBER, "1", 1.0, 1.0e8,
     "upper bound of the RLS covariance (not below initial_covariance)"),
    ("rls/min_slip", ("rls", "min_slip"), NUMBER, "1", 0.0, 0.05, "no RLS update below this slip"),
    ("rls/min_wheel_speed_rad_s", ("rls", "min_wheel_speed_rad_s"), NUMBER, "rad/s", 0.0, 50.0,
     "no RLS update below this wheel speed"),
    ("rls/slope_bounds", ("rls", "slope_bounds"), BOUNDS, "1", 0.0, 200.0,
     "[low, high] clamp of the RLS slope estimate"),
    ("kalman/measurement_sigma/engine_speed_rad_s", ("kalman", "measurement_sigma", "engine_speed_rad_s"),
     NUMBER, "rad/s", 1e-6, 50.0, "V: engine speed sensor noise (standard deviation)"),
    ("kalman/measurement_sigma/wheel_speed_rad_s", ("kalman", "measurement_sigma", "wheel_speed_rad_s"),
     NUMBER, "rad/s", 1e-6, 10.0, "V: driven-wheel speed noise (standard deviation)"),
    ("kalman/measurement_sigma/vehicle_speed_m_s", ("kalman", "measurement_sigma", "vehicle_speed_m_s"),
     NUMBER, "m/s", 1e-6, 5.0, "V: vehicle speed noise (standard deviation)"),
    ("kalman/process_sigma/engine_speed_rad_s", ("kalman", "process_sigma", "engine_speed_rad_s"),
     NUMBER, "rad/s", 1e-6, 50.0, "W: engine speed model error per period (standard deviation)"),
    ("kalman/process_sigma/wheel_speed_rad_s", ("kalman", "process_sigma", "wheel_speed_rad_s"),
     NUMBER, "rad/s", 1e-6, 10.0, "W: wheel speed model error per period (standard deviation)"),
    ("kalman/process_sigma/shaft_twist_rad", ("kalman", "process_sigma", "shaft_twist_rad"),
     NUMBER, "rad", 1e-9, 0.1, "W: shaft twist model error per period (standard deviation)"),
    ("kalman/process_sigma/vehicle_speed_m_s", ("kalman", "process_sigma", "vehicle_speed_m_s"),
     NUMBER, "m/s", 1e-6, 5.0, "W: vehicle speed model error per period (standard deviation)"),
    ("envelope/max_abs_nm", ("envelope", "max_abs_nm"), NUMBER, "N m", 0.1, 150.0,
     "bound on |compensation torque|"),
    ("envelope/max_rate_nm_s", ("envelope", "max_rate_nm_s"), NUMBER, "N m/s", 1.0, 10000.0,
     "bound on the compensation torque's rate of change"),
)

# Top-level groups a writer may put to (the Zenoh access control is built from these).
WRITABLE_GROUPS = ("regimes", "controller", "switch", "rls", "kalman", "envelope")


def parameter_table(document: Mapping[str, Any]) -> dict[str, Parameter]:
    """Every calibratable parameter of ``document`` (an ecu.toml tree), by key."""
    table = {key: Parameter(key, path, kind, unit, low, high, text)
             for key, path, kind, unit, low, high, text in _STATIC}
    for index, regime in enumerate(document.get("regimes", [])):
        name = regime.get("name", "")
        if not name or set(name) & _KEY_CHARS_FORBIDDEN:
            raise ConfigError("<calibration>", f"regimes[{index}].name",
                              f"{name!r} cannot be a key chunk (no '/', '*', '$', '?', '#', '@', space)")
        prefix = f"regimes/{name}"
        table[f"{prefix}/F"] = Parameter(f"{prefix}/F", ("regimes", index, "F"), WEIGHT, WEIGHT_UNIT, 0.0, 1.0e6,
                                         f"{name}: terminal weight F on e (symmetric, positive semidefinite)")
        table[f"{prefix}/Q"] = Parameter(f"{prefix}/Q", ("regimes", index, "Q"), WEIGHT, WEIGHT_UNIT, 0.0, 1.0e6,
                                         f"{name}: stage weight Q on e (symmetric, positive semidefinite)")
        table[f"{prefix}/R"] = Parameter(f"{prefix}/R", ("regimes", index, "R"), NUMBER, "1/(N m)^2", 1.0e-6, 1.0e3,
                                         f"{name}: weight R on the compensation torque (> 0)")
        table[f"{prefix}/min_slope"] = Parameter(
            f"{prefix}/min_slope", ("regimes", index, "min_slope"), NUMBER, "1", 0.1, 100.0,
            f"{name}: Table I threshold, switch to {name} when d mu / d s >= this")
    return table


# -- values ----------------------------------------------------------------------------------

def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _describe_type(value: Any) -> str:
    return f"{type(value).__name__} {value!r}"[:80]


def check_value(param: Parameter, value: Any) -> Any:
    """``value`` as the parameter stores it (floats for numbers); raise ``CalibrationError``
    when its type, shape or range is wrong (steps 2 and 3 of the module docstring)."""
    key, low, high = param.key, param.low, param.high

    def number(v: Any, what: str = "") -> float:
        if not _is_number(v):
            raise CalibrationError(key, f"{what}must be a number, got {_describe_type(v)}")
        if not math.isfinite(v):
            raise CalibrationError(key, f"{what}must be finite, got {v!r}")
        return float(v)

    if param.kind == NUMBER:
        v = number(value)
        if not low <= v <= high:
            raise CalibrationError(key, f"{v!r} is outside the calibration limits [{low:g}, {high:g}] {param.unit}")
        return v
    if param.kind == INTEGER:
        if isinstance(value, bool) or not isinstance(value, int):
            raise CalibrationError(key, f"must be an integer, got {_describe_type(value)}")
        if not low <= value <= high:
            raise CalibrationError(key, f"{value} is outside the calibration limits [{low:g}, {high:g}] {param.unit}")
        return value
    if param.kind == BOUNDS:
        if not isinstance(value, list) or len(value) != 2:
            raise CalibrationError(key, f"must be [low, high], got {_describe_type(value)}")
        pair = [number(v, "each bound ") for v in value]
        if not low <= pair[0] < pair[1] <= high:
            raise CalibrationError(key, f"{pair} must satisfy {low:g} <= low < high <= {high:g}")
        return pair
    if param.kind == WEIGHT:
        if isinstance(value, list) and len(value) == 3 and all(_is_number(v) for v in value):
            diagonal = [number(v, "each entry ") for v in value]
            matrix = np.diag(diagonal)
            stored: list = diagonal
        elif (isinstance(value, list) and len(value) == 3
              and all(isinstance(row, list) and len(row) == 3 for row in value)):
            stored = [[number(v, "each entry ") for v in row] for row in value]
            matrix = np.array(stored)
        else:
            raise CalibrationError(key, f"must be a diagonal [a, b, c] or a 3x3 matrix [[..], [..], [..]], "
                                        f"got {_describe_type(value)}")
        if np.abs(matrix).max() > high:
            raise CalibrationError(key, f"an entry exceeds the calibration limit |entry| <= {high:g} {param.unit}")
        if not np.allclose(matrix, matrix.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(matrix).max())):
            raise CalibrationError(key, "must be symmetric")
        smallest = float(np.linalg.eigvalsh(matrix).min())
        if smallest < -1e-12 * max(1.0, np.abs(matrix).max()):
            raise CalibrationError(key, f"must be positive semidefinite (smallest eigenvalue {smallest:.4g})")
        return stored
    raise AssertionError(f"unknown parameter kind {param.kind}")


def _get(document: Mapping[str, Any], path: tuple[str | int, ...]) -> Any:
    node: Any = document
    for part in path:
        node = node[part]
    return node


def _set(document: dict[str, Any], path: tuple[str | int, ...], value: Any) -> None:
    node: Any = document
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value


def _matrix(value: list) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    return np.diag(arr) if arr.shape == (3,) else arr


def same_value(a: Any, b: Any) -> bool:
    """Equal as parameter values: a diagonal [a, b, c] equals the diagonal matrix it stands for."""
    if isinstance(a, list) and isinstance(b, list):
        try:
            return bool(np.array_equal(_matrix(a), _matrix(b)))
        except (TypeError, ValueError):
            return False
    return a == b


# -- settings --------------------------------------------------------------------------------

def settings_from_config(cfg: EcuConfig, base: EcuSettings, source: Path | None = None) -> EcuSettings:
    """``base`` with every calibratable field taken from the validated ``cfg``.

    The vehicle model, the roads, the period and the estimator structure stay those of
    ``base`` (they are not calibratable online); the result is what ``load_ecu_settings`` would
    build from a file holding ``cfg`` (tested).
    """
    regimes = []
    for entry in cfg.regimes:
        regimes.append(Regime(name=entry.name, road_model=entry.road_model, min_slope=entry.min_slope,
                              terminal_weight=_matrix(entry.F), output_weight=_matrix(entry.Q),
                              input_weight=np.array([[entry.R]])))
    regimes.sort(key=lambda r: -r.min_slope)
    return dataclasses.replace(
        base,
        source=source or base.source,
        horizon_steps=cfg.controller.horizon_steps,
        regimes=tuple(regimes),
        measurement_cov=cfg.kalman.measurement_sigma.variances(),
        process_cov=cfg.kalman.process_sigma.variances(),
        rls=cfg.rls,
        switch=cfg.switch,
        envelope=cfg.envelope,
    )


# What a controller learns while it runs (set by its reset() and first step).  Everything
# else it holds is derived from its settings at construction (weights, packed vectors, caches).
_DYNAMIC_STATE = ("_rls", "_switch", "_road_model_id", "_compensation_nm", "_previous_demand_nm",
                  "_initialized", "_friction", "_reference", "_x_prior", "_s_prior")


def recalibrated(controller: Any, settings: EcuSettings) -> Any:
    """A controller like ``controller`` (an ``AntiShuffleController``: same class, mode and
    backend) built on ``settings``, that carries on from ``controller``'s state.

    The dynamic state (estimate, covariance, RLS, switch, reference, last command) moves
    over, so a change acts like a calibration write on a real ECU: no re-initialization,
    no jump beyond what the new values ask for, and the output envelope still bounds the
    rate.  Everything derived from the settings is built afresh by the constructor, so no
    cache of the old weights survives.  Costs one construction (~0.2 ms with the compiled
    backend).  Tests: ``test_recalibrated_controller_matches_a_fresh_one`` (nothing stale)
    and ``test_recalibrating_to_the_same_settings_changes_nothing`` (no state lost); the
    friction estimator and the reference move over as objects, which is right as long as
    their parameters are not calibratable.
    """
    backend = getattr(controller, "backend", None)
    kwargs = {"backend": backend} if backend is not None else {}
    fresh = type(controller)(settings, controller.mode, **kwargs)
    state = vars(controller)
    for name in _DYNAMIC_STATE:
        if name in state:
            setattr(fresh, name, state[name])
    return fresh


# -- a calibration set -----------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Change:
    key: str
    old: Any
    new: Any
    unit: str

    def as_dict(self) -> dict[str, Any]:
        return {"key": self.key, "old": self.old, "new": self.new, "unit": self.unit}


@dataclass(frozen=True)
class CalibrationSet:
    """A configuration document and the settings built from it; never mutated."""

    document: Mapping[str, Any]
    settings: EcuSettings
    parameters: Mapping[str, Parameter]

    @classmethod
    def from_settings(cls, settings: EcuSettings) -> CalibrationSet:
        """The set the ECU started with: ``settings`` and the file it was loaded from."""
        document = read_toml(settings.source)
        validate_model(EcuConfig, document, settings.source)
        return cls(document=document, settings=settings, parameters=parameter_table(document))

    def value(self, key: str) -> Any:
        return _get(self.document, self.parameters[key].path)

    def values(self) -> dict[str, Any]:
        return {key: _get(self.document, p.path) for key, p in self.parameters.items()}

    def with_changes(self, changes: Mapping[str, Any]) -> tuple[CalibrationSet, tuple[Change, ...]]:
        """A new set with ``changes`` (key -> JSON value) applied, and the changes that differ
        from this set's values; raises ``CalibrationError`` and leaves this set as it is when
        any of them is invalid."""
        if not isinstance(changes, Mapping) or not changes:
            raise CalibrationError("", "a write needs at least one parameter")
        document = copy.deepcopy(dict(self.document))
        applied: list[Change] = []
        for key, value in changes.items():
            param = self.parameters.get(key)
            if param is None:
                raise CalibrationError(key, "not a calibratable parameter (antishuffle calib get lists them)")
            new = check_value(param, value)
            old = _get(document, param.path)
            _set(document, param.path, new)
            if not same_value(old, new):
                applied.append(Change(key, old, new, param.unit))
        if not applied:
            return self, ()
        try:
            cfg = validate_model(EcuConfig, document, self.settings.source)
        except ConfigError as exc:
            keys = ", ".join(c.key for c in applied)
            reason = exc.reason.removeprefix("Value error, ")
            where = f"{exc.key}: " if exc.key else ""
            raise CalibrationError(keys if len(applied) == 1 else "",
                                   f"the configuration would be invalid: {where}{reason}") from None
        settings = settings_from_config(cfg, self.settings)
        return CalibrationSet(document=document, settings=settings, parameters=self.parameters), tuple(applied)


def diff_documents(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[list[Change], list[str]]:
    """(calibratable parameters that differ, dotted paths of other settings that differ)."""
    table_a, table_b = parameter_table(a), parameter_table(b)
    changes = []
    for key in list(table_a) + [k for k in table_b if k not in table_a]:
        pa, pb = table_a.get(key), table_b.get(key)
        va = _get(a, pa.path) if pa else None
        vb = _get(b, pb.path) if pb else None
        if not same_value(va, vb):
            changes.append(Change(key, va, vb, (pa or pb).unit))
    calibratable = {p.path for p in table_a.values()} | {p.path for p in table_b.values()}
    others: list[str] = []

    def walk(x: Any, y: Any, path: tuple) -> None:
        if path in calibratable:
            return
        if isinstance(x, dict) and isinstance(y, dict):
            for k in list(x) + [k for k in y if k not in x]:
                walk(x.get(k), y.get(k), path + (k,))
        elif isinstance(x, list) and isinstance(y, list) and len(x) == len(y) and path == ("regimes",):
            for i, (xi, yi) in enumerate(zip(x, y)):
                walk(xi, yi, path + (i,))
        elif x != y:
            others.append(".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in path).replace(".[", "["))

    walk(dict(a), dict(b), ())
    return changes, others


# -- TOML output -----------------------------------------------------------------------------

def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot write the non-finite number {value!r}")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_value(key)


def dumps_document(document: Mapping[str, Any], header: str = "") -> str:
    """The document as TOML that ``tomllib`` reads back equal (tables, arrays of tables,
    inline tables one level down), with ``header`` as a leading comment."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    scalars = {k: v for k, v in document.items()
               if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(i, dict) for i in v))}
    for k, v in scalars.items():
        lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in document.items():
        if k in scalars:
            continue
        tables = [v] if isinstance(v, dict) else v
        for table in tables:
            lines += ["", f"[{_toml_key(k)}]" if isinstance(v, dict) else f"[[{_toml_key(k)}]]"]
            lines += [f"{_toml_key(tk)} = {_toml_value(tv)}" for tk, tv in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


_FILE_REFERENCES = ("vehicle_file", "roads_file")   # [controller] keys, relative to the file


def relocate_document(document: Mapping[str, Any], source: Path, target: Path) -> dict[str, Any]:
    """A copy of ``document`` (read from ``source``) whose file references (vehicle_file,
    roads_file) point to the same files when the copy is saved as ``target``."""
    doc = with_absolute_files(document, source)
    controller = doc.get("controller", {})
    for name in _FILE_REFERENCES:
        if name in controller:
            controller[name] = os.path.relpath(controller[name], Path(target).resolve().parent)
    return doc


def with_absolute_files(document: Mapping[str, Any], source: Path) -> dict[str, Any]:
    """A copy of ``document`` (read from ``source``) with absolute file references, so that two
    documents from different directories compare equal when they name the same files."""
    doc = copy.deepcopy(dict(document))
    controller = doc.get("controller", {})
    for name in _FILE_REFERENCES:
        if name in controller:
            controller[name] = str((Path(source).resolve().parent / controller[name]).resolve())
    return doc


# -- the hand-over to the control task -------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Request:
    """One write, validated: the changes it makes (empty when it changed nothing)."""

    request_id: str
    source: str
    changes: tuple[Change, ...]
    received_unix_s: float


@dataclass(frozen=True, slots=True)
class Update:
    """Everything validated since the last cycle boundary, as the set to run on from now."""

    calibration: CalibrationSet
    requests: tuple[Request, ...]

    @property
    def settings(self) -> EcuSettings:
        return self.calibration.settings


@dataclass(frozen=True, slots=True)
class Applied:
    """A request as the control task applied it."""

    request: Request
    cycle: int             # the first cycle (0-based; = ecu/telemetry seq) run on the new values
    t_s: float             # ECU time base, at the start of that cycle
    unix_time_s: float
    change_count: int      # changes applied since start, this request's included


class CalibrationExchange:
    """Validated parameter sets, from the calibration thread to the 50 Hz task.

    ``submit`` runs on the calibration thread; ``take_update`` and ``applied`` on the control
    task, once per cycle at most, before the cycle computes anything.  ``on_applied`` is
    called on the control task for every applied request: it must not block (hand the record
    to another thread).  ``running`` is the set the control task runs on.
    """

    def __init__(self, initial: CalibrationSet, *, writes_enabled: bool,
                 on_applied: Callable[[Applied], None] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.writes_enabled = writes_enabled
        self._on_applied = on_applied
        self._clock = clock
        self._lock = threading.Lock()
        self._running = initial
        self._latest = initial                 # running plus everything staged (calibration thread)
        self._pending: Update | None = None     # guarded by _lock
        self.change_count = 0                  # written by the control task only

    @property
    def running(self) -> CalibrationSet:
        return self._running

    @property
    def latest(self) -> CalibrationSet:
        """What the next cycle will run on (the running set plus what is staged)."""
        return self._latest

    def submit(self, changes: Mapping[str, Any], *, source: str, request_id: str) -> Request:
        """Validate ``changes`` against the latest set and stage them for the next cycle.

        Raises ``CalibrationError`` (nothing staged) when writes are disabled or a value is
        invalid.  A request whose values equal the current ones is returned with no changes
        and stages nothing.
        """
        if not self.writes_enabled:
            raise CalibrationError("", "calibration writes are disabled in this ECU's config "
                                       "([calibration] writes = false)")
        new_set, changed = self._latest.with_changes(changes)
        request = Request(request_id=request_id, source=source, changes=changed, received_unix_s=self._clock())
        if not changed:
            return request
        with self._lock:
            previous = self._pending.requests if self._pending is not None else ()
            self._pending = Update(calibration=new_set, requests=previous + (request,))
            self._latest = new_set
        return request

    def take_update(self) -> Update | None:
        """The staged update, handed over once; ``None`` (one attribute read) when there is none."""
        if self._pending is None:
            return None
        with self._lock:
            update, self._pending = self._pending, None
        return update

    def applied(self, update: Update, *, cycle: int, t_s: float) -> None:
        """Record that the control task runs on ``update`` from ``cycle`` on."""
        self._running = update.calibration
        now = self._clock()
        for request in update.requests:
            self.change_count += len(request.changes)
            if self._on_applied is not None:
                self._on_applied(Applied(request=request, cycle=cycle, t_s=t_s, unix_time_s=now,
                                         change_count=self.change_count))


__all__ = [
    "Applied", "BOUNDS", "CalibrationError", "CalibrationExchange", "CalibrationSet", "Change", "INTEGER",
    "NUMBER", "Parameter", "Request", "Update", "WEIGHT", "WRITABLE_GROUPS", "check_value", "diff_documents", "dumps_document", "parameter_table", "relocate_document",
    "recalibrated", "settings_from_config", "with_absolute_files",
]
