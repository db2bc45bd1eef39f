"""Zenoh telemetry of a running ECU, seen by an independent subscriber process; and a
clean exit on SIGTERM with Zenoh open."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time

import pytest

from antishuffle.apps.bus_loop import run_over_bus
from antishuffle.telemetry.publisher import TelemetryPublisher
from antishuffle.telemetry.schema import validate_sample
from antishuffle.telemetry.session import open_session


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _write_configs(tmp_path, port: int):
    common = '"scouting": {"multicast": {"enabled": false}, "gossip": {"enabled": false}}'
    listen = tmp_path / "listen.json5"
    listen.write_text('{"mode": "peer", "listen": {"endpoints": ["tcp/127.0.0.1:%d"]}, '
                      '"connect": {"endpoints": []}, %s}' % (port, common))
    client = tmp_path / "client.json5"
    client.write_text('{"mode": "client", "connect": {"endpoints": ["tcp/127.0.0.1:%d"]}, '
                      '"listen": {"endpoints": []}, %s}' % (port, common))
    return listen, client


def test_independent_subscriber_receives_documented_telemetry(settings, paper, tmp_path):
    listen, client = _write_configs(tmp_path, _free_port())
    record = tmp_path / "telemetry.jsonl"
    short = paper.__class__(**{**paper.__dict__, "duration_s": 2.0})
    with open_session(listen) as session, TelemetryPublisher(session) as publisher:
        sub = subprocess.Popen([sys.executable, "-m", "antishuffle.apps.cli", "telemetry", "--config", str(client),
                                "--key", "antishuffle/**", "--record", str(record), "--duration", "60",
                                "--count", "60", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        while not publisher.has_subscribers("ecu/telemetry") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert publisher.has_subscribers("ecu/telemetry"), "the subscriber never connected"
        run = run_over_bus(short, settings, "alqt", {"interface": "virtual", "channel": "t-zenoh"},
                           ecu_telemetry=publisher, plant_telemetry=publisher)
        out, err = sub.communicate(timeout=60)
    assert sub.returncode == 0, err
    assert run.ecu.cycles == 100
    lines = [json.loads(line) for line in record.read_text().splitlines()]
    assert len(lines) == 60
    keys = {line["key"] for line in lines}
    assert "antishuffle/ecu/telemetry" in keys
    for line in lines:
        assert validate_sample(line["key"], line["data"]) == [], line
    ecu = [line["data"] for line in lines if line["key"] == "antishuffle/ecu/telemetry"]
    assert all(s["mode"] == "ACTIVE" for s in ecu[5:])
    assert [s["seq"] for s in ecu] == sorted(s["seq"] for s in ecu)


def test_ecu_exits_cleanly_on_sigterm_with_zenoh_open(tmp_path):
    listen, _ = _write_configs(tmp_path, _free_port())
    proc = subprocess.Popen([sys.executable, "-m", "ecu", "--interface", "virtual", "--telemetry", str(listen),
                             "--time-base", "monotonic",
                             "--stats-json", str(tmp_path / "stats.json")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    for line in proc.stdout:
        if "ready" in line or time.monotonic() > deadline:
            break
    time.sleep(0.5)  # let it run a few (input-less, safe) cycles
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "stopped after" in out
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["cycles"] > 5 and stats["safe_cycles"] == stats["cycles"]


@pytest.mark.parametrize("service", ["ecu", "plant_sim"])
def test_a_taken_telemetry_port_is_one_configuration_error(tmp_path, service):
    """A second ECU (or a plant told to listen) on a telemetry port another process holds:
    Zenoh's TelemetryConnectError escaped as a traceback; now a ConfigError naming the key."""
    port = _free_port()
    listen, _ = _write_configs(tmp_path, port)
    with open_session(listen):  # the first one, holding the port
        got = subprocess.run([sys.executable, "-m", service, "--interface", "virtual", "--telemetry", str(listen)],
                             capture_output=True, text=True, timeout=120)
    assert got.returncode == 2 and "Traceback" not in got.stderr, got.stderr
    errors = [line for line in got.stderr.splitlines() if line.startswith("configuration error")]
    assert len(errors) == 1, got.stderr
    assert errors[0].startswith(f"configuration error: {listen}: key 'listen/endpoints': cannot open the "
                                f"telemetry endpoint: Can not create a new TCP listener bound to tcp/127.0.0.1:{port}")
    assert errors[0].endswith("another process listens there (a second ECU or plant?): stop it, "
                              "or give this one another port in listen/endpoints"), errors[0]
    assert ".rs:" not in errors[0]
