"""The schema is the contract: field lists as specified, validation, the README table."""

from __future__ import annotations

import pytest
from telemetry_helpers import example_fields

from antishuffle.telemetry.schema import (
    SCHEMA_VERSION,
    STREAMS,
    Field,
    check_key_prefix,
    render_markdown,
    validate_sample,
)

HEADER = ("schema", "t_s", "seq")

SPECIFIED_FIELDS = {
    "ecu/telemetry": (
        "t_s", "seq", "engine_speed_rad_s", "wheel_speed_rad_s", "vehicle_speed_m_s",
        "demand_torque_nm", "est_engine_speed_rad_s", "est_wheel_speed_rad_s",
        "est_shaft_twist_rad", "est_vehicle_speed_m_s", "slope_estimate", "road_class",
        "regime", "compensation_nm", "applied_compensation_nm", "torque_measured", "active", "mode",
        "compute_time_us", "rx_tx_latency_us", "fault_flags", "faults", "invalid_inputs"),
    "ecu/status": ("t_s", "seq", "road_class", "slope_estimate", "fault_flags", "faults",
                   "overrun_count", "cycles", "calibration_changes"),
    "plant/truth": (
        "t_s", "seq", "engine_speed_rad_s", "wheel_speed_rad_s", "shaft_twist_rad",
        "vehicle_speed_m_s", "accel_m_s2", "road", "true_slope", "slip_ratio",
        "engine_torque_nm", "demand_torque_nm", "compensation_applied_nm"),
}


def sample(stream: str, **changes: object) -> dict[str, object]:
    obj = {"schema": SCHEMA_VERSION, "t_s": 1.5, "seq": 7, **example_fields()[stream]}
    obj.update(changes)
    return obj


@pytest.mark.parametrize("stream", list(SPECIFIED_FIELDS))
def test_field_lists_are_the_specified_ones_plus_the_schema_version(stream):
    assert STREAMS[stream].field_names == ("schema",) + SPECIFIED_FIELDS[stream]


def test_string_and_flag_fields_have_the_specified_types():
    types = {f.name: f.type for f in STREAMS["ecu/telemetry"].fields}
    assert (types["road_class"], types["regime"], types["mode"]) == ("string",) * 3
    assert (types["active"], types["fault_flags"], types["faults"]) == ("boolean", "integer", "string[]")


def test_every_field_has_a_description_and_number_fields_a_unit():
    for stream in STREAMS.values():
        for f in stream.fields:
            assert f.description, f.name
            if f.type == "number":
                assert f.unit, f"{stream.name}.{f.name} has no unit"


@pytest.mark.parametrize("stream", list(SPECIFIED_FIELDS))
@pytest.mark.parametrize("prefix", ["antishuffle", "bench/run7"])
def test_a_complete_sample_conforms_under_any_prefix(stream, prefix):
    assert validate_sample(f"{prefix}/{stream}", sample(stream)) == []
    assert validate_sample(stream, sample(stream)) == []


@pytest.mark.parametrize(("changes", "expected"), [
    ({"engine_speed_rad_s": "fast"}, "engine_speed_rad_s: expected a number"),
    ({"active": 1}, "active: expected true or false"),
    ({"fault_flags": True}, "fault_flags: expected an integer"),
    ({"seq": 1.0}, "seq: expected an integer"),
    ({"seq": -1}, "seq: expected a non-negative integer"),
    ({"faults": ["a", 3]}, "faults: expected a list of strings"),
    ({"road_class": None}, "road_class: null is not allowed"),
    ({"t_s": None}, "t_s: null is not allowed"),
    ({"compute_time_us": float("nan")}, "compute_time_us: nan is not finite"),
    ({"schema": SCHEMA_VERSION + 1}, f"schema: version {SCHEMA_VERSION + 1}"),
    ({"spare": 0}, "spare: not a field of ecu/telemetry"),
])
def test_problems_name_the_field(changes, expected):
    problems = validate_sample("antishuffle/ecu/telemetry", sample("ecu/telemetry", **changes))
    assert any(p.startswith(expected) for p in problems), problems


def test_nullable_numbers_accept_null_and_integers_count_as_numbers():
    obj = sample("ecu/telemetry", slope_estimate=None, rx_tx_latency_us=None, compensation_nm=0)
    assert validate_sample("antishuffle/ecu/telemetry", obj) == []


def test_a_missing_field_and_a_wrong_payload_are_reported():
    obj = sample("ecu/status")
    del obj["cycles"]
    assert validate_sample("antishuffle/ecu/status", obj) == ["cycles: missing"]
    assert validate_sample("antishuffle/ecu/status", [1, 2]) == [
        "ecu/status: payload is list, expected a JSON object"]


def test_an_unknown_key_is_reported():
    (problem,) = validate_sample("antishuffle/ecu/secret", {})
    assert "unknown telemetry key 'antishuffle/ecu/secret'" in problem


def test_markdown_has_one_table_per_key_with_every_field():
    text = render_markdown(prefix="antishuffle")
    for stream in STREAMS.values():
        assert f"### `antishuffle/{stream.name}`" in text
        for f in stream.fields:
            assert f"| `{f.name}` | {f.type}" in text
    assert "| `est_shaft_twist_rad` | number, nullable | rad |" in text
    assert "| field | type | unit | description |" in text


@pytest.mark.parametrize("prefix", ["", "/antishuffle", "antishuffle/", "a//b", "anti*", "a/**"])
def test_bad_key_prefixes_are_rejected(prefix):
    with pytest.raises(ValueError, match="prefix"):
        check_key_prefix(prefix)


def test_only_numbers_may_be_nullable():
    with pytest.raises(ValueError, match="nullable"):
        Field("road", "string", "", "road id", nullable=True)
