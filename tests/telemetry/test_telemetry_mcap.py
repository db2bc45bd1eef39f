"""`antishuffle telemetry --record FILE.mcap`: MCAP with one JSON channel per key and the JSON
Schemas of the telemetry schema, read back with the mcap library."""

from __future__ import annotations

import json
import threading

from mcap.reader import make_reader
from telemetry_helpers import example_fields
from test_telemetry_recorder import parse, write_client_config

from antishuffle.apps import telemetry as cli
from antishuffle.telemetry.mcap_recorder import McapRecorder
from antishuffle.telemetry.publisher import TelemetryPublisher
from antishuffle.telemetry.schema import STREAMS, SCHEMA_VERSION, json_schema, validate_sample
from antishuffle.telemetry.subscriber import ReceivedSample


def read_mcap(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(schema, channel, message) for schema, channel, message in reader.iter_messages()]
    return summary, messages


def test_json_schema_of_every_stream_requires_its_fields():
    for stream in STREAMS.values():
        schema = json_schema(stream)
        assert schema["required"] == list(stream.field_names) and schema["additionalProperties"] is False
        assert schema["properties"]["schema"]["const"] == SCHEMA_VERSION
    comp = json_schema(STREAMS["ecu/telemetry"])["properties"]
    assert comp["compensation_nm"]["type"] == "number" and comp["compensation_nm"]["unit"] == "N m"
    assert comp["slope_estimate"]["type"] == ["number", "null"]
    assert comp["faults"]["type"] == "array"


def test_cli_records_mcap_with_schemas_and_counts_from_a_live_publisher(tmp_path, listening, port, capsys):
    record = tmp_path / "rec.mcap"
    args = parse(["--record", str(record), "--config", str(write_client_config(tmp_path, port)),
                  "--count", "90", "--duration", "20", "--quiet"])
    stop = threading.Event()

    def publish_until_stopped() -> None:  # the ECU and the plant, in another thread of this test
        with TelemetryPublisher(listening) as telemetry:
            t_s = 0.0
            while not stop.is_set():
                telemetry.publish_telemetry(t_s, example_fields()["ecu/telemetry"])
                telemetry.publish_status(t_s, example_fields()["ecu/status"])
                telemetry.publish_truth(t_s, example_fields()["plant/truth"])
                t_s += 0.02
                stop.wait(0.02)

    ecu = threading.Thread(target=publish_until_stopped)
    ecu.start()
    try:
        assert cli.run(args) == 0
    finally:
        stop.set()
        ecu.join(5.0)
    assert "90 samples received" in capsys.readouterr().err
    summary, messages = read_mcap(record)
    assert len(messages) == 90 == summary.statistics.message_count
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == set(STREAMS)
    for name, schema in schemas.items():
        assert schema.encoding == "jsonschema"
        assert json.loads(schema.data) == json_schema(STREAMS[name])
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {f"antishuffle/{name}" for name in STREAMS}
    per_channel = summary.statistics.channel_message_counts
    assert sum(per_channel.values()) == 90 and all(n >= 25 for n in per_channel.values())
    previous: dict[str, int] = {}
    for schema, channel, message in messages:
        assert channel.message_encoding == "json" and schema.name == channel.topic.split("/", 1)[1]
        data = json.loads(message.data)
        assert validate_sample(channel.topic, data) == []
        assert message.sequence == data["seq"] and message.sequence > previous.get(channel.topic, -1)
        previous[channel.topic] = message.sequence


def test_undecodable_samples_are_counted_not_written_and_the_file_is_closed_on_error(tmp_path):
    path = tmp_path / "bad.mcap"
    try:
        with McapRecorder(path) as recorder:
            recorder(ReceivedSample("antishuffle/ecu/status", None, 1.7e9, error="JSONDecodeError: x", raw=b"\xff"))
            recorder(ReceivedSample("antishuffle/other", {"seq": 1}, 1.7e9))
            raise RuntimeError("the receive loop failed")
    except RuntimeError:
        pass
    assert recorder.closed and (recorder.count, recorder.skipped) == (1, 1)
    summary, messages = read_mcap(path)            # complete: summary and index written
    assert [c.topic for _, c, _ in messages] == ["antishuffle/other"] and messages[0][0] is None
