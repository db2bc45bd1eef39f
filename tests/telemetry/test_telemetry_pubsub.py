"""Publisher and subscriber in two sessions (one listening, one connecting) on 127.0.0.1."""

from __future__ import annotations

import json
import time

import pytest
from telemetry_helpers import connecting_session, example_fields, free_port, wait_until

from antishuffle.telemetry.publisher import TelemetryPublisher, encode_payload
from antishuffle.telemetry.sink import NullPublisher, RecordingSink, SinkBase
from antishuffle.telemetry.schema import SCHEMA_VERSION, STREAMS, validate_sample
from antishuffle.telemetry.subscriber import MAX_NESTING_DEPTH, JsonLinesRecorder, SampleQueue, decode_json, subscribe

MATCH_TIMEOUT_S = 5.0


def drain(samples: SampleQueue, n: int, timeout_s: float = 3.0) -> list:
    deadline = time.monotonic() + timeout_s
    got = []
    while len(got) < n and time.monotonic() < deadline:
        sample = samples.get(0.05)
        if sample is not None:
            got.append(sample)
    return got


@pytest.mark.parametrize("publisher_side", ["connecting", "listening"])
def test_subscriber_in_the_other_session_receives_conforming_samples(listening, connecting, publisher_side):
    pub_session, sub_session = (connecting, listening) if publisher_side == "connecting" else (listening, connecting)
    samples = SampleQueue()
    subscriber = subscribe(sub_session, "antishuffle/**", samples)
    try:
        with TelemetryPublisher(pub_session, strict=True) as telemetry:
            assert wait_until(lambda: all(telemetry.has_subscribers(s) for s in STREAMS), MATCH_TIMEOUT_S)
            fields = example_fields()
            for step in range(3):
                t_s = 0.02 * step
                assert telemetry.publish_telemetry(t_s, fields["ecu/telemetry"])
                assert telemetry.publish_status(t_s, fields["ecu/status"])
                assert telemetry.publish_truth(t_s, fields["plant/truth"])
            got = drain(samples, 9)
    finally:
        subscriber.undeclare()
    assert len(got) == 9
    by_key: dict[str, list] = {}
    for s in got:
        assert s.error is None
        assert validate_sample(s.key, s.data) == [], (s.key, s.data)
        by_key.setdefault(s.key, []).append(s.data)
    assert sorted(by_key) == ["antishuffle/ecu/status", "antishuffle/ecu/telemetry", "antishuffle/plant/truth"]
    for key, payloads in by_key.items():
        assert [p["seq"] for p in payloads] == [0, 1, 2], key
        assert [p["t_s"] for p in payloads] == [0.0, 0.02, 0.04], key
        assert all(p["schema"] == SCHEMA_VERSION for p in payloads)
    assert by_key["antishuffle/ecu/telemetry"][0] == {"schema": SCHEMA_VERSION, "t_s": 0.0, "seq": 0,
                                                      **example_fields()["ecu/telemetry"]}


def test_clients_of_the_hub_receive_each_other_through_it(listening, port):
    # The monitor and the plant both connect with client-connect.json5; the hub routes.
    with connecting_session(port, "client-connect.json5") as plant, \
            connecting_session(port, "client-connect.json5") as monitor:
        samples = SampleQueue()
        subscriber = subscribe(monitor, "antishuffle/plant/truth", samples)
        try:
            with TelemetryPublisher(plant, streams=("plant/truth",)) as telemetry:
                assert wait_until(lambda: telemetry.has_subscribers("plant/truth"), MATCH_TIMEOUT_S)
                assert telemetry.publish_truth(0.5, example_fields()["plant/truth"])
                (got,) = drain(samples, 1)
        finally:
            subscriber.undeclare()
    assert got.key == "antishuffle/plant/truth" and validate_sample(got.key, got.data) == []


def test_key_prefix_is_configurable_and_non_finite_numbers_arrive_as_null(listening, connecting):
    samples = SampleQueue()
    subscriber = subscribe(listening, "bench/**", samples)
    try:
        with TelemetryPublisher(connecting, key_prefix="bench/run1", streams=("ecu/telemetry",)) as telemetry:
            assert telemetry.keys == {"ecu/telemetry": "bench/run1/ecu/telemetry"}
            assert wait_until(lambda: telemetry.has_subscribers("ecu/telemetry"), MATCH_TIMEOUT_S)
            fields = dict(example_fields()["ecu/telemetry"], slope_estimate=float("nan"),
                          est_shaft_twist_rad=float("inf"))
            assert telemetry.publish_telemetry(1.0, fields)
            (got,) = drain(samples, 1)
    finally:
        subscriber.undeclare()
    assert got.key == "bench/run1/ecu/telemetry"
    assert got.data["slope_estimate"] is None and got.data["est_shaft_twist_rad"] is None
    assert validate_sample(got.key, got.data) == []


def test_a_header_field_in_the_fields_cannot_override_the_header(listening):
    with TelemetryPublisher(listening, streams=("ecu/status",)) as telemetry:
        fields = dict(example_fields()["ecu/status"], seq=99, schema=0)
        telemetry.publish_status(2.0, fields)
        assert telemetry.stats["ecu/status"].attempts == 1


def test_encoding_is_compact_json_and_handles_numpy_like_scalars():
    class FakeNumpyScalar:  # what numpy.int64 / float32 offer: .item()
        def __init__(self, value):
            self.value = value

        def item(self):
            return self.value

    data = encode_payload({"a": FakeNumpyScalar(3), "b": FakeNumpyScalar(float("nan")), "c": [1.5]})
    assert data == b'{"a":3,"b":null,"c":[1.5]}'


def _publish_many(telemetry: TelemetryPublisher, n: int) -> list[float]:
    fields = example_fields()["ecu/telemetry"]
    durations = []
    for i in range(n):
        t0 = time.perf_counter()
        telemetry.publish_telemetry(0.02 * i, fields)
        durations.append(time.perf_counter() - t0)
    return durations


def test_publishing_with_no_subscriber_anywhere_does_not_block(listening):
    with TelemetryPublisher(listening) as telemetry:
        t0 = time.perf_counter()
        durations = _publish_many(telemetry, 1000)
        total = time.perf_counter() - t0
        assert telemetry.error_count == 0
    assert total < 1.0
    assert max(durations) < 0.05  # one call: far below the 20 ms period on average, bounded


def test_publishing_while_the_hub_is_absent_does_not_block():
    nobody = free_port()  # nothing listens here: the peer keeps retrying in the background
    with connecting_session(nobody) as session, TelemetryPublisher(session) as telemetry:
        t0 = time.perf_counter()
        durations = _publish_many(telemetry, 1000)
        total = time.perf_counter() - t0
    assert total < 1.0
    assert max(durations) < 0.05


def test_publishing_on_a_closed_session_counts_errors_and_does_not_raise(port):
    session = connecting_session(port)
    telemetry = TelemetryPublisher(session)
    session.close()
    for i in range(3):
        assert telemetry.publish_status(float(i), example_fields()["ecu/status"]) is False
    stats = telemetry.stats["ecu/status"]
    assert (stats.attempts, stats.published, stats.errors) == (3, 0, 3)
    assert stats.last_error
    telemetry.close()
    telemetry.close()


def test_publishing_after_close_is_a_no_op(listening):
    telemetry = TelemetryPublisher(listening)
    telemetry.close()
    assert telemetry.closed
    assert telemetry.publish_truth(0.0, example_fields()["plant/truth"]) is False
    assert telemetry.stats["plant/truth"].published == 0


def test_an_unencodable_value_is_counted_not_raised(listening):
    with TelemetryPublisher(listening) as telemetry:
        assert telemetry.publish_status(0.0, {"faults": object()}) is False
        assert telemetry.stats["ecu/status"].errors == 1


def test_strict_mode_rejects_a_sample_that_does_not_match_the_schema(listening):
    with TelemetryPublisher(listening, strict=True) as telemetry:
        with pytest.raises(ValueError, match="cycles: missing"):
            fields = dict(example_fields()["ecu/status"])
            del fields["cycles"]
            telemetry.publish_status(0.0, fields)


def test_an_undeclared_stream_raises(listening):
    with TelemetryPublisher(listening, streams=("ecu/status",)) as telemetry:
        with pytest.raises(ValueError, match="not declared"):
            telemetry.publish_truth(0.0, example_fields()["plant/truth"])
    with pytest.raises(ValueError, match="unknown telemetry streams"):
        TelemetryPublisher(listening, streams=("ecu/secret",))


def test_null_publisher_does_nothing():
    telemetry = NullPublisher()
    with telemetry:
        for stream, fields in example_fields().items():
            assert telemetry.publish(stream, 0.0, fields) is False
        assert telemetry.publish_telemetry(0.0, {}) is False
        assert telemetry.publish_status(0.0, {}) is False
        assert telemetry.publish_truth(0.0, {}) is False
        assert telemetry.stats == {} and telemetry.keys == {} and telemetry.error_count == 0
        assert telemetry.has_subscribers("ecu/telemetry") is False
    telemetry.close()
    telemetry.close()


def test_null_publisher_has_the_publisher_interface():
    public = {n for n in dir(TelemetryPublisher) if not n.startswith("_")}
    assert public <= set(dir(NullPublisher))


def test_every_sink_has_the_per_stream_methods_of_one_base():
    for sink in (TelemetryPublisher, NullPublisher, RecordingSink):
        assert issubclass(sink, SinkBase)
        for method in ("publish_telemetry", "publish_status", "publish_truth"):
            assert getattr(sink, method) is getattr(SinkBase, method), (sink, method)


def test_a_recording_sink_keeps_every_sample_and_passes_it_on():
    inner = RecordingSink()
    outer = RecordingSink(then=inner)
    fields = example_fields()
    assert outer.publish_telemetry(0.02, fields["ecu/telemetry"]) is True
    assert outer.publish_status(0.1, fields["ecu/status"]) is True
    assert outer.publish_truth(0.1, fields["plant/truth"]) is True
    assert outer.telemetry == [{"t_s": 0.02, **fields["ecu/telemetry"]}]
    assert outer.status == [{"t_s": 0.1, **fields["ecu/status"]}]
    assert outer.truth == [{"t_s": 0.1, **fields["plant/truth"]}]
    assert inner.samples == outer.samples
    muted = RecordingSink(then=NullPublisher())
    assert muted.publish_telemetry(0.0, {}) is False and muted.telemetry == [{"t_s": 0.0}]


def test_an_undecodable_payload_reaches_the_callback_with_an_error(listening, connecting):
    samples = SampleQueue()
    subscriber = subscribe(listening, "antishuffle/**", samples)
    try:
        publisher = connecting.zenoh.declare_publisher("antishuffle/ecu/telemetry")
        assert wait_until(lambda: publisher.matching_status.matching, MATCH_TIMEOUT_S)
        publisher.put(b"\xff not json")
        (got,) = drain(samples, 1)
        publisher.undeclare()
    finally:
        subscriber.undeclare()
    assert got.data is None and got.raw == b"\xff not json" and "Error" in got.error


FOREIGN = {  # payloads a foreign publisher sent on the ECU's keys (a tester's run), with why each is refused
    "deep": (b"[" * 5000 + b"]" * 5000, f"nested deeper than {MAX_NESTING_DEPTH} levels"),
    "nan": (b'{"schema": 2, "t_s": NaN, "seq": -1}', "NaN is not JSON"),
    "infinity": (b'{"schema": 2, "t_s": Infinity, "seq": 1}', "Infinity is not JSON"),
    "1e400": (b'{"schema": 2, "t_s": 1.0, "compensation_nm": 1e400}', "1e400 is out of the range of a double"),
    # an integer the view's float() (and any double-based reader) cannot take
    "10**400": (b'{"schema": 2, "t_s": 1' + b"0" * 400 + b"}", "1" + "0" * 39 + "... is out of the range of a double"),
}


def _refuse_constant(name):
    raise AssertionError(f"{name} in the recording")


@pytest.mark.parametrize("payload, why", FOREIGN.values(), ids=FOREIGN.keys())
def test_a_foreign_payload_is_recorded_undecodable_as_strict_json(listening, connecting, tmp_path, payload, why):
    """Before: '[' * 5000 raised RecursionError in Zenoh's thread (logged, the sample lost);
    NaN and 1e400 decoded and the recorder wrote NaN/Infinity, which is not JSON."""
    samples = SampleQueue()
    subscriber = subscribe(listening, "antishuffle/**", samples)
    try:
        publisher = connecting.zenoh.declare_publisher("antishuffle/ecu/telemetry")
        assert wait_until(lambda: publisher.matching_status.matching, MATCH_TIMEOUT_S)
        publisher.put(payload)
        (got,) = drain(samples, 1)
        publisher.undeclare()
    finally:
        subscriber.undeclare()
    assert got.data is None and got.raw == payload and got.error.startswith(f"ValueError: {why}"), got.error
    with JsonLinesRecorder(tmp_path / "run.jsonl") as recorder:
        recorder(got)
    (line,) = (tmp_path / "run.jsonl").read_text().splitlines()
    record = json.loads(line, parse_constant=_refuse_constant)
    assert record["data"] is None and record["raw"] == payload.decode() and why in record["error"]


def test_strict_decoding_keeps_every_payload_the_schema_allows():
    nested = b"[" * MAX_NESTING_DEPTH + b"]" * MAX_NESTING_DEPTH
    assert decode_json(nested) == json.loads(nested)
    assert decode_json(b'{"t_s": 1.5e308, "seq": 12345678901234567890, "faults": ["a"], "x": null}') == \
        {"t_s": 1.5e308, "seq": 12345678901234567890, "faults": ["a"], "x": None}
    with pytest.raises(ValueError, match=f"nested deeper than {MAX_NESTING_DEPTH} levels"):
        decode_json(b"[" + nested + b"]")
