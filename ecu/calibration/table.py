"""The calibration parameter table: every value that may change while the car drives.

A parameter is named by a key below ``antishuffle/ecu/params`` and sits at a path in the
ECU's configuration *document* (the TOML tree of ``config/ecu.toml`` as plain data, the
format the ECU loads at start):

    regimes/<name>/F, Q          3x3 weights on e (eq. 8), a diagonal [a, b, c] or a full matrix
    regimes/<name>/R             weight on the compensation torque
    regimes/<name>/min_slope     the Table I switch threshold of that regime
    switch/hysteresis, switch/dwell_s
    controller/horizon_steps     N
    rls/forgetting, rls/max_covariance, rls/min_slip, rls/min_wheel_speed_rad_s, rls/slope_bounds
    kalman/measurement_sigma/*   V, as standard deviations (V = diag(sigma^2)), like ecu.toml
    kalman/process_sigma/*       W per period, likewise
    envelope/max_abs_nm, envelope/max_rate_nm_s   (only ever lowered: limits bind, tightened online)

Each has a kind (how its JSON value must look), a unit, *calibration limits* (tighter than
the start-up schema: what may change while the car drives) and a description.  The other
settings (vehicle and road models, the period, the estimator's initialization) need a
restart.  Here too: reading and writing a value at its path, comparing two values, and the
differences between two documents.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from antishuffle.config.loader import ConfigError
from ecu.weights import as_weight_matrix

# Parameter kinds: how a value must look in JSON.
NUMBER = "number"      # a finite JSON number
INTEGER = "integer"    # a JSON number without fraction
WEIGHT = "weight3"     # [a, b, c] (a diagonal) or [[..], [..], [..]] (3x3); limits bound |entry|
BOUNDS = "bounds"      # [low, high]

WEIGHT_UNIT = "1/(rad/s)^2"   # F and Q weigh e = [engine speed / i, wheel speed, their difference]
_KEY_CHARS_FORBIDDEN = set("/*$?#@ ")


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


# A safety limit may only be tightened while the car drives: its upper calibration limit is
# the value of the document the ECU started with.
LIMIT_AT_START = None

# key, document path, kind, unit, low, high, description
_STATIC: tuple[tuple[str, tuple[str, ...], str, str, float, float | None, str], ...] = (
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
    # the upper limits of these two are the start-up file's values (parameter_table)
    ("envelope/max_abs_nm", ("envelope", "max_abs_nm"), NUMBER, "N m", 0.1, LIMIT_AT_START,
     "bound on |compensation torque|; online only lower than at start"),
    ("envelope/max_rate_nm_s", ("envelope", "max_rate_nm_s"), NUMBER, "N m/s", 1.0, LIMIT_AT_START,
     "bound on the compensation torque's rate of change; online only lower than at start"),
)

# Top-level groups a writer may put to (the Zenoh access control is built from these).
WRITABLE_GROUPS = ("regimes", "controller", "switch", "rls", "kalman", "envelope")


def parameter_table(document: Mapping[str, Any]) -> dict[str, Parameter]:
    """Every calibratable parameter of ``document`` (an ecu.toml tree), by key; the safety
    limits' upper calibration limits are ``document``'s own values (pass the start-up file's)."""
    table = {}
    for key, path, kind, unit, low, high, text in _STATIC:
        if high is LIMIT_AT_START:
            high = float(value_at(document, path))
        table[key] = Parameter(key, path, kind, unit, low, high, text)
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


def value_at(document: Mapping[str, Any], path: tuple[str | int, ...]) -> Any:
    """The value at ``path`` of ``document`` (a parameter's ``path``)."""
    node: Any = document
    for part in path:
        node = node[part]
    return node


def set_value_at(document: dict[str, Any], path: tuple[str | int, ...], value: Any) -> None:
    """Set the value at ``path`` of ``document`` (in place)."""
    node: Any = document
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value


def same_value(a: Any, b: Any) -> bool:
    """Equal as parameter values: a diagonal [a, b, c] equals the diagonal matrix it stands for."""
    if a == b:
        return True
    if isinstance(a, list) and isinstance(b, list):  # a diagonal against a full matrix?
        try:
            return bool(np.array_equal(as_weight_matrix(a, "a"), as_weight_matrix(b, "b")))
        except (TypeError, ValueError):
            return False
    return False


@dataclass(frozen=True, slots=True)
class Change:
    key: str
    old: Any
    new: Any
    unit: str

    def as_dict(self) -> dict[str, Any]:
        return {"key": self.key, "old": self.old, "new": self.new, "unit": self.unit}


def diff_documents(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[list[Change], list[str]]:
    """(calibratable parameters that differ, dotted paths of other settings that differ)."""
    table_a, table_b = parameter_table(a), parameter_table(b)
    changes = []
    for key in list(table_a) + [k for k in table_b if k not in table_a]:
        pa, pb = table_a.get(key), table_b.get(key)
        va = value_at(a, pa.path) if pa else None
        vb = value_at(b, pb.path) if pb else None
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
