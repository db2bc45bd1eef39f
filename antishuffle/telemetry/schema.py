"""The telemetry contract: key expressions and the fields of each key's payload.

Every sample is one UTF-8 JSON object (Zenoh encoding ``application/json``) published on
``<prefix>/<stream>``, with ``prefix`` = ``antishuffle`` unless configured otherwise:

    <prefix>/ecu/telemetry   every ECU step (20 ms): inputs, estimates, command, timing
    <prefix>/ecu/status      slow ECU summary: road class, faults, deadline overruns
    <prefix>/plant/truth     the plant simulator's true state, for comparison with the estimates

Every payload starts with the same three header fields: ``schema`` (``SCHEMA_VERSION``),
``t_s`` (the publisher's time base, seconds) and ``seq`` (a per-key counter that starts at 0
and grows by one per publish attempt, so a gap at the receiver means lost samples).

Conventions: units are SI and are also carried by the field names (``_rad_s``, ``_nm``,
``_us``); positive torque drives the car forward; ``shaft_twist_rad`` is engine angle / gear
ratio - wheel angle; slopes are the tangent slope d mu / d s of the tyre friction curve
(dimensionless, unit "1").  JSON has no NaN or infinity: a number field marked *nullable*
carries ``null`` when its value is unavailable or not finite; a non-nullable field must
always be a finite number.

This module is plain data and pure functions (no Zenoh import), so the README generator and
offline tools can use it.  Bump ``SCHEMA_VERSION`` whenever a field is added, removed,
renamed or changes meaning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

SCHEMA_VERSION = 2
DEFAULT_KEY_PREFIX = "antishuffle"

# Field types, as they appear in the JSON payload.
NUMBER = "number"          # JSON number (int or float); bool is not a number here
INTEGER = "integer"        # JSON number without fraction; bool is not an integer here
BOOLEAN = "boolean"
STRING = "string"
STRING_LIST = "string[]"   # JSON array of strings

_TYPES = (NUMBER, INTEGER, BOOLEAN, STRING, STRING_LIST)


@dataclass(frozen=True, slots=True)
class Field:
    """One payload field: its JSON name and type, SI unit ("1" = dimensionless, "" = none)."""

    name: str
    type: str
    unit: str
    description: str
    nullable: bool = False  # null allowed (value unavailable or not finite); numbers only

    def __post_init__(self) -> None:
        if self.type not in _TYPES:
            raise ValueError(f"field {self.name!r}: unknown type {self.type!r}, expected one of {_TYPES}")
        if self.nullable and self.type != NUMBER:
            raise ValueError(f"field {self.name!r}: only number fields may be nullable")


@dataclass(frozen=True, slots=True)
class Stream:
    """One key's payload: ``name`` is the key below the prefix, e.g. ``"ecu/telemetry"``."""

    name: str
    description: str
    fields: tuple[Field, ...]

    def key(self, prefix: str = DEFAULT_KEY_PREFIX) -> str:
        return f"{prefix}/{self.name}"

    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)


_HEADER = (
    Field("schema", INTEGER, "", f"payload schema version (this document: {SCHEMA_VERSION})"),
    Field("t_s", NUMBER, "s", "sample time on the publisher's time base"),
    Field("seq", INTEGER, "", "per-key counter from 0, +1 per publish attempt; a gap means lost samples"),
)

ECU_TELEMETRY = Stream(
    "ecu/telemetry",
    "Published by the ECU every 20 ms step: the bus inputs it used, its estimates, the command it sent and its timing.",
    _HEADER + (
        Field("engine_speed_rad_s", NUMBER, "rad/s", "engine (crankshaft) speed as received on the bus", nullable=True),
        Field("wheel_speed_rad_s", NUMBER, "rad/s", "driven-wheel speed as received on the bus", nullable=True),
        Field("vehicle_speed_m_s", NUMBER, "m/s", "vehicle speed as received on the bus", nullable=True),
        Field("demand_torque_nm", NUMBER, "N m", "driver's engine torque demand as received on the bus", nullable=True),
        Field("est_engine_speed_rad_s", NUMBER, "rad/s", "Kalman estimate of the engine speed", nullable=True),
        Field("est_wheel_speed_rad_s", NUMBER, "rad/s", "Kalman estimate of the driven-wheel speed", nullable=True),
        Field("est_shaft_twist_rad", NUMBER, "rad", "Kalman estimate of the shaft twist (engine angle / i - wheel angle)", nullable=True),
        Field("est_vehicle_speed_m_s", NUMBER, "m/s", "Kalman estimate of the vehicle speed", nullable=True),
        Field("slope_estimate", NUMBER, "1", "RLS estimate of the friction-curve slope d mu / d s", nullable=True),
        Field("road_class", STRING, "", "road class the slope estimate selects (Table I)"),
        Field("regime", STRING, "", "weight regime in force this step (Table I, after hysteresis and dwell)"),
        Field("compensation_nm", NUMBER, "N m", "compensation torque sent this step, after limits; 0 when inactive"),
        Field("applied_compensation_nm", NUMBER, "N m", "compensation the estimator took as applied over the last "
              "period: ActualTorque - DriverDemandTorque of this cycle's EMS_EngineData, else the last command",
              nullable=True),
        Field("torque_measured", BOOLEAN, "", "true when that is the engine's report; false: EMS_EngineData gave "
              "none this cycle and the estimator assumed its own command"),
        Field("active", BOOLEAN, "", "true when the compensation is being applied"),
        Field("mode", STRING, "", "ECU operating mode"),
        Field("compute_time_us", NUMBER, "us", "time spent in this step's numerics"),
        Field("rx_tx_latency_us", NUMBER, "us", "from reception of the input frame to transmission of the command frame", nullable=True),
        Field("fault_flags", INTEGER, "", "active faults as a bit field (0 = none)"),
        Field("faults", STRING_LIST, "", "names of the active faults, same information as fault_flags"),
        Field("invalid_inputs", STRING_LIST, "", "input messages not valid this cycle (timeout, CRC, counter, ...)"),
    ),
)

ECU_STATUS = Stream(
    "ecu/status",
    "Published by the ECU at a low rate: a summary for dashboards and health checks.",
    _HEADER + (
        Field("road_class", STRING, "", "road class the slope estimate selects (Table I)"),
        Field("slope_estimate", NUMBER, "1", "RLS estimate of the friction-curve slope d mu / d s", nullable=True),
        Field("fault_flags", INTEGER, "", "active faults as a bit field (0 = none)"),
        Field("faults", STRING_LIST, "", "names of the active faults, same information as fault_flags"),
        Field("overrun_count", INTEGER, "", "20 ms steps that missed their deadline since start"),
        Field("cycles", INTEGER, "", "20 ms steps run since start"),
        Field("calibration_changes", INTEGER, "", "online calibration changes applied since start (0 without calibration)"),
    ),
)

PLANT_TRUTH = Stream(
    "plant/truth",
    "Published by the plant simulator: the true state, for comparison with the ECU's estimates.",
    _HEADER + (
        Field("engine_speed_rad_s", NUMBER, "rad/s", "true engine (crankshaft) speed"),
        Field("wheel_speed_rad_s", NUMBER, "rad/s", "true driven-wheel speed"),
        Field("shaft_twist_rad", NUMBER, "rad", "true shaft twist (engine angle / i - wheel angle)"),
        Field("vehicle_speed_m_s", NUMBER, "m/s", "true vehicle speed"),
        Field("accel_m_s2", NUMBER, "m/s^2", "true longitudinal acceleration of the vehicle"),
        Field("road", STRING, "", "id of the road surface in force (a table of config/roads.toml)"),
        Field("true_slope", NUMBER, "1", "slope d mu / d s of the true road's friction curve at the current slip"),
        Field("slip_ratio", NUMBER, "1", "driving slip ratio of the driven wheels (positive under traction)"),
        Field("engine_torque_nm", NUMBER, "N m", "torque applied to the engine: demand plus compensation, as the plant saw it"),
        Field("demand_torque_nm", NUMBER, "N m", "driver's torque demand"),
        Field("compensation_applied_nm", NUMBER, "N m", "compensation torque the plant applied (the last command received)"),
    ),
)

STREAMS: dict[str, Stream] = {s.name: s for s in (ECU_TELEMETRY, ECU_STATUS, PLANT_TRUTH)}


def check_key_prefix(prefix: str) -> str:
    """Return ``prefix`` if it is a plain key (no wildcards, no empty chunks); raise otherwise."""
    if not prefix or prefix.startswith("/") or prefix.endswith("/") or "//" in prefix:
        raise ValueError(f"key prefix {prefix!r} must be non-empty, without leading, trailing or double '/'")
    bad = set(prefix) & set("*$?#")
    if bad:
        raise ValueError(f"key prefix {prefix!r} must not contain {''.join(sorted(bad))!r} (wildcard characters)")
    return prefix


def stream_for_key(key: str) -> Stream | None:
    """The stream whose name ends ``key`` (any prefix, or none), or ``None``."""
    for stream in STREAMS.values():
        if key == stream.name or key.endswith("/" + stream.name):
            return stream
    return None


def _check_value(f: Field, value: Any) -> str | None:
    """Why ``value`` does not fit field ``f``, or ``None`` when it does."""
    if value is None:
        return None if f.nullable else f"{f.name}: null is not allowed"
    if f.type == NUMBER:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"{f.name}: expected a number, got {type(value).__name__} {value!r}"
        if not math.isfinite(value):
            return f"{f.name}: {value!r} is not finite (JSON cannot carry it)"
    elif f.type == INTEGER:
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{f.name}: expected an integer, got {type(value).__name__} {value!r}"
        if value < 0:
            return f"{f.name}: expected a non-negative integer, got {value}"
    elif f.type == BOOLEAN:
        if not isinstance(value, bool):
            return f"{f.name}: expected true or false, got {type(value).__name__} {value!r}"
    elif f.type == STRING:
        if not isinstance(value, str):
            return f"{f.name}: expected a string, got {type(value).__name__} {value!r}"
    elif f.type == STRING_LIST:
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            return f"{f.name}: expected a list of strings, got {value!r}"
    return None


def validate_sample(key: str, obj: Any) -> list[str]:
    """Problems of the decoded payload ``obj`` received on ``key``; empty when it conforms.

    ``key`` may be a full key expression with any prefix (``antishuffle/ecu/status``) or a
    bare stream name (``ecu/status``).  Checks: known key, JSON object, schema version, every
    field present with its type, no unexpected fields.
    """
    stream = stream_for_key(key)
    if stream is None:
        known = ", ".join(STREAMS)
        return [f"unknown telemetry key {key!r}: expected one ending in one of {known}"]
    if not isinstance(obj, dict):
        return [f"{stream.name}: payload is {type(obj).__name__}, expected a JSON object"]
    problems = []
    if "schema" in obj and obj["schema"] != SCHEMA_VERSION:
        problems.append(f"schema: version {obj['schema']!r}, this reader knows {SCHEMA_VERSION}")
    for f in stream.fields:
        if f.name not in obj:
            problems.append(f"{f.name}: missing")
            continue
        problem = _check_value(f, obj[f.name])
        if problem is not None:
            problems.append(problem)
    known_names = set(stream.field_names)
    for name in obj:
        if name not in known_names:
            problems.append(f"{name}: not a field of {stream.name}")
    return problems


_JSON_TYPES = {NUMBER: "number", INTEGER: "integer", BOOLEAN: "boolean", STRING: "string"}


def json_schema(stream: Stream) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one stream's payload: every field required, no
    other field, units in each field's description and in ``unit``; what MCAP files carry
    (encoding ``jsonschema``) for Foxglove and PlotJuggler."""
    properties: dict[str, Any] = {}
    for f in stream.fields:
        if f.type == STRING_LIST:
            spec: dict[str, Any] = {"type": "array", "items": {"type": "string"}}
        else:
            spec = {"type": [_JSON_TYPES[f.type], "null"] if f.nullable else _JSON_TYPES[f.type]}
            if f.type == INTEGER:
                spec["minimum"] = 0
        unit = f" [{f.unit}]" if f.unit and f.unit != "1" else ""
        spec["description"] = f.description + unit
        if f.unit:
            spec["unit"] = f.unit
        properties[f.name] = spec
    properties["schema"]["const"] = SCHEMA_VERSION
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": stream.name,
            "description": stream.description, "type": "object", "properties": properties,
            "required": list(stream.field_names), "additionalProperties": False}


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|")


def render_markdown(prefix: str = DEFAULT_KEY_PREFIX, *, heading_level: int = 3) -> str:
    """The schema as Markdown: one section and one table (field, type, unit, description) per key."""
    check_key_prefix(prefix)
    hashes = "#" * heading_level
    lines = [
        f"Telemetry schema version {SCHEMA_VERSION}. Each sample is one JSON object "
        "(encoding `application/json`); `nullable` numbers are `null` when unavailable or not finite.",
        "",
    ]
    for stream in STREAMS.values():
        lines += [f"{hashes} `{stream.key(prefix)}`", "", stream.description, "",
                  "| field | type | unit | description |", "| --- | --- | --- | --- |"]
        for f in stream.fields:
            type_text = f"{f.type}, nullable" if f.nullable else f.type
            lines.append(f"| `{f.name}` | {type_text} | {_md_cell(f.unit) or '-'} | {_md_cell(f.description)} |")
        lines.append("")
    return "\n".join(lines)
