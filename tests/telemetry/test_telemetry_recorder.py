"""Recorder, printer, receive loop and the `antishuffle telemetry` command."""

from __future__ import annotations

import argparse
import io
import json
import threading
import time

import pytest
from telemetry_helpers import example_fields, free_port, wait_until

from antishuffle.apps import telemetry as cli
from antishuffle.telemetry.publisher import TelemetryPublisher
from antishuffle.telemetry.schema import SCHEMA_VERSION, validate_sample
from antishuffle.telemetry.subscriber import (
    JsonLinesRecorder,
    ReceivedSample,
    SamplePrinter,
    SampleQueue,
    receive_loop,
)


def status_sample(seq: int) -> ReceivedSample:
    data = {"schema": SCHEMA_VERSION, "t_s": seq * 0.5, "seq": seq, **example_fields()["ecu/status"]}
    return ReceivedSample("antishuffle/ecu/status", data, received_unix_s=1.7e9 + seq)


def read_lines(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_recorder_writes_one_flushed_json_line_per_sample(tmp_path):
    path = tmp_path / "run.jsonl"
    with JsonLinesRecorder(path) as recorder:
        recorder.write(status_sample(0))
        assert len(read_lines(path)) == 1  # on disk before close: flushed per line
        recorder(status_sample(1))
        recorder(ReceivedSample("antishuffle/ecu/status", None, 1.7e9, error="JSONDecodeError: x", raw=b"\xffoops"))
        assert recorder.count == 3
    assert recorder.closed
    lines = read_lines(path)
    assert [line["key"] for line in lines] == ["antishuffle/ecu/status"] * 3
    assert [line["data"]["seq"] for line in lines[:2]] == [0, 1]
    assert validate_sample(lines[0]["key"], lines[0]["data"]) == []
    assert lines[2]["data"] is None and lines[2]["error"] == "JSONDecodeError: x"
    assert lines[2]["raw"] == "\ufffdoops"
    recorder.close()  # twice is fine
    with pytest.raises(ValueError, match="closed"):
        recorder.write(status_sample(2))


def test_recorder_closes_on_keyboard_interrupt_inside_the_receive_loop(tmp_path):
    path = tmp_path / "run.jsonl"
    samples = SampleQueue()
    for seq in range(5):
        samples(status_sample(seq))

    def interrupt_at_the_fourth(sample: ReceivedSample) -> None:
        if sample.data["seq"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        with JsonLinesRecorder(path) as recorder:
            receive_loop(samples, [recorder, interrupt_at_the_fourth])
    assert recorder.closed
    assert [line["data"]["seq"] for line in read_lines(path)] == [0, 1, 2, 3]  # complete lines only


def test_receive_loop_stops_on_count_duration_and_flag():
    samples = SampleQueue()
    for seq in range(10):
        samples(status_sample(seq))
    seen: list[int] = []
    assert receive_loop(samples, [lambda s: seen.append(s.data["seq"])], count=3) == 3
    assert seen == [0, 1, 2]

    t0 = time.monotonic()
    assert receive_loop(SampleQueue(), [], duration_s=0.15) == 0
    assert 0.1 < time.monotonic() - t0 < 1.0

    stop = threading.Event()
    stop.set()
    assert receive_loop(samples, [], stop=stop) == 0


def test_sample_queue_drops_new_samples_when_full():
    samples = SampleQueue(maxsize=2)
    for seq in range(5):
        samples(status_sample(seq))
    assert (len(samples), samples.dropped) == (2, 3)
    assert samples.get(0).data["seq"] == 0


def test_printer_prints_header_then_fields():
    out = io.StringIO()
    printer = SamplePrinter(out, fields=["road_class", "slope_estimate", "faults"])
    printer(status_sample(4))
    printer(ReceivedSample("antishuffle/ecu/status", None, 0.0, error="JSONDecodeError: bad"))
    assert out.getvalue().splitlines() == [
        'antishuffle/ecu/status seq=4 t_s=2 road_class=wet slope_estimate=12 '
        'faults=["wheel_speed_timeout","counter_error"]',
        "antishuffle/ecu/status !! JSONDecodeError: bad",
    ]


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    cli.add_arguments(sub.add_parser("telemetry"))
    return parser.parse_args(["telemetry", *argv])


def write_client_config(tmp_path, port: int, timeout_ms: int = 2000):
    path = tmp_path / "client.json5"
    path.write_text(f"""{{
        mode: "client",
        connect: {{ endpoints: ["tcp/127.0.0.1:{port}"], timeout_ms: {timeout_ms} }},
        listen: {{ endpoints: [] }},
        scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
    }}""")
    return path


def test_cli_records_count_samples_from_a_live_publisher(tmp_path, listening, port, capsys):
    record = tmp_path / "rec.jsonl"
    args = parse(["--record", str(record), "--config", str(write_client_config(tmp_path, port)),
                  "--key", "antishuffle/ecu/*", "--count", "5", "--duration", "8", "--quiet"])
    stop = threading.Event()

    def publish_until_stopped() -> None:  # the ECU side, in another thread of this test
        with TelemetryPublisher(listening) as telemetry:
            t_s = 0.0
            while not stop.is_set():
                telemetry.publish_status(t_s, example_fields()["ecu/status"])
                telemetry.publish_truth(t_s, example_fields()["plant/truth"])  # not subscribed
                t_s += 0.02
                stop.wait(0.02)

    ecu = threading.Thread(target=publish_until_stopped)
    ecu.start()
    try:
        rc = cli.run(args)
    finally:
        stop.set()
        ecu.join(5.0)
    assert rc == 0
    lines = read_lines(record)
    assert len(lines) == 5
    assert {line["key"] for line in lines} == {"antishuffle/ecu/status"}
    assert all(validate_sample(line["key"], line["data"]) == [] for line in lines)
    assert "5 samples received" in capsys.readouterr().err


def test_cli_rejects_a_non_loopback_config_with_status_2(tmp_path, capsys):
    config = tmp_path / "bad.json5"
    config.write_text('{ mode: "client", connect: { endpoints: ["tcp/192.168.7.7:7447"] }, listen: { endpoints: [] } }')
    assert cli.run(parse(["--config", str(config), "--count", "1"])) == 2
    err = capsys.readouterr().err
    assert str(config) in err and "connect/endpoints" in err


def test_cli_without_a_hub_fails_with_status_1(tmp_path, capsys):
    args = parse(["--config", str(write_client_config(tmp_path, free_port(), timeout_ms=200)), "--count", "1"])
    t0 = time.monotonic()
    assert cli.run(args) == 1
    assert time.monotonic() - t0 < 5.0
    assert "could not open" in capsys.readouterr().err


def test_cli_arguments_reject_non_positive_limits():
    with pytest.raises(SystemExit):
        parse(["--count", "0"])
    with pytest.raises(SystemExit):
        parse(["--duration", "-1"])


def test_cli_main_prints_samples_until_duration(tmp_path, listening, port, capsys):
    config = write_client_config(tmp_path, port)
    with TelemetryPublisher(listening, streams=("ecu/status",)) as telemetry:
        ticker = threading.Event()

        def publish() -> None:
            # Wait for the command's subscriber, then publish a few samples.
            if wait_until(lambda: telemetry.has_subscribers("ecu/status"), 5.0):
                for i in range(3):
                    telemetry.publish_status(float(i), example_fields()["ecu/status"])
            ticker.set()

        thread = threading.Thread(target=publish)
        thread.start()
        rc = cli.main(["--config", str(config), "--count", "3", "--duration", "8"])
        thread.join(5.0)
    assert rc == 0 and ticker.is_set()
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[:2] for line in out] == [["antishuffle/ecu/status", f"seq={i}"] for i in range(3)]
