"""The ``timing`` and ``replay`` commands beyond a file: a live bus, the histogram, the
realtime replay, the entry point."""

from __future__ import annotations

import json
import re
import subprocess
import threading
import time

import can
import pytest
from logs_helpers import GOLDEN_LOG, PYTHON, REPO, child_env, periodic_frames, run_cli, write_log
from netns_probe import NETNS_COMMAND, private_netns_problem

import antishuffle.apps.timing as timing_module
from antishuffle.apps.cli import main as cli_main
from antishuffle.apps.replay import replay
from antishuffle.netns import UDP_MULTICAST_DEFAULT_GROUP
from antishuffle.timing import load_log


def test_timing_of_a_live_bus(tmp_path, monkeypatch, capsys):
    channel = "timing-live-test"
    opened = threading.Event()
    real_open_bus = timing_module.open_bus

    def open_and_tell(cfg, **options):
        bus = real_open_bus(cfg, **options)
        opened.set()
        return bus

    # where timing looks it up: patched in antishuffle.bus alone, it was missed once an earlier
    # test had imported antishuffle.apps.timing (the sender then waited, the capture saw nothing)
    monkeypatch.setattr(timing_module, "open_bus", open_and_tell)
    frames = periodic_frames(cycles=20)

    def send() -> None:
        with real_open_bus({"interface": "virtual", "channel": channel}) as bus:
            opened.wait(10.0)
            start = time.monotonic()
            for msg in frames:
                time.sleep(max(0.0, start + (msg.timestamp - frames[0].timestamp) - time.monotonic()))
                bus.send(msg)

    sender = threading.Thread(target=send)
    sender.start()
    out, saved = tmp_path / "live.json", tmp_path / "live.blf"
    try:
        rc = cli_main(["timing", "--interface", "virtual", "--channel", channel, "--duration", "0.8",
                       "--json", str(out), "--save", str(saved)])
    finally:
        opened.set()
        sender.join(10.0)
    assert rc == 0
    data = json.loads(out.read_text())
    assert data["messages"]["ESC_WheelSpeedFront"]["count"] == 20
    assert data["messages"]["ESC_WheelSpeedFront"]["mean_period_ms"] == pytest.approx(20.0, abs=3.0)
    assert data["latency"]["unanswered"] == 0
    assert len(load_log(saved)) == len(frames)
    assert "capturing virtual:timing-live-test for 0.8 s" in capsys.readouterr().err


NOTHING_SEEN = (r"error: no frames seen on {where} in 0\.[56] s: is the plant or the ECU running, on this "
                r"interface and channel\?")


def test_a_live_capture_of_no_frame_is_an_error_not_an_empty_table(tmp_path, capsys):
    # was: a table of 0 frames and exit 0
    saved = tmp_path / "live.blf"
    assert cli_main(["timing", "--interface", "virtual", "--channel", "timing-silent-test", "--duration", "0.5",
                     "--save", str(saved)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and not saved.exists()
    progress, verdict = captured.err.splitlines()
    assert progress == "timing: capturing virtual:timing-silent-test for 0.5 s"
    assert re.fullmatch(NOTHING_SEEN.format(where="virtual:timing-silent-test"), verdict), verdict


@pytest.mark.skipif(private_netns_problem() is not None, reason="no private network namespace")
def test_a_live_udp_multicast_capture_of_no_frame_names_the_group():
    proc = subprocess.run([*NETNS_COMMAND, PYTHON, "-m", "antishuffle.apps.cli", "timing", "--interface",
                           "udp_multicast", "--duration", "0.5"], capture_output=True, text=True, timeout=120,
                          cwd=REPO, env=child_env())
    assert proc.returncode == 2 and proc.stdout == "", proc.stdout
    verdict = proc.stderr.splitlines()[-1]
    assert re.fullmatch(NOTHING_SEEN.format(where=re.escape(f"udp_multicast:{UDP_MULTICAST_DEFAULT_GROUP}")),
                        verdict), proc.stderr


def test_timing_needs_a_file_or_a_bus(capsys):
    assert cli_main(["timing"]) == 2
    assert cli_main(["timing", "--interface", "virtual"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_the_histogram_is_a_png(tmp_path):
    path = write_log(tmp_path / "bus.blf", periodic_frames(cycles=60, jitter_s={10: 0.003, 30: -0.002}))
    png = tmp_path / "hist.png"
    assert cli_main(["timing", str(path), "--histogram", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_the_entry_point_on_the_demo_log(tmp_path):
    out = tmp_path / "t.json"
    proc = run_cli(["timing", str(GOLDEN_LOG), "--json", str(out)])
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    # the demo runs lockstep: every frame on the nominal schedule of simulated time (to the
    # resolution of a float64 date, 2**-22 s ~ 0.24 us, as python-can reads it)
    for name, m in data["messages"].items():
        assert m["p99_dev_ms"] == pytest.approx(0.0, abs=5e-4), name
    assert data["latency"] == {"trigger": "ESC_WheelSpeedFront", "response": "ASC_TorqueComp", "triggers": 150,
                               "answered": 150, "unanswered": 0, "p50_ms": 0.0, "p99_ms": 0.0, "max_ms": 0.0,
                               "min_ms": 0.0, "negative": 0}


def test_realtime_replay_keeps_the_recorded_pace():
    golden = load_log(GOLDEN_LOG)
    frames = [m for m in golden if m.timestamp - golden.timestamps[0] < 0.5]     # 25 cycles
    start = time.monotonic()
    result = replay(frames, realtime=True)
    elapsed = time.monotonic() - start
    assert elapsed > 0.45                       # it waited (no upper bound: a first step may compile)
    assert result.triggers == 25
    # the live ECU's time base: its own deadline may add a cycle when a trigger comes late
    assert result.cycles >= 25
    comps = [s.message for s in result.sent if s.message.arbitration_id == 0x120 and not s.final]
    assert len(comps) == result.cycles
    assert comps[-1].timestamp - comps[0].timestamp == pytest.approx(0.48, abs=0.1)


def test_replay_of_a_missing_or_damaged_file(tmp_path, capsys):
    assert cli_main(["replay", str(tmp_path / "nope.blf")]) == 2
    bad = tmp_path / "bad.blf"
    bad.write_bytes(GOLDEN_LOG.read_bytes()[:3000])
    assert cli_main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "nope.blf" in err and f"{bad}: damaged at byte" in err


def test_capture_needs_a_bound():
    from antishuffle.timing import capture

    with can.Bus(interface="virtual", channel="x") as bus, pytest.raises(ValueError):
        capture(bus)
