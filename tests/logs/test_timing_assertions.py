"""The requirement helpers: pass on a clean log, fail with the offending frames named, on a
file path, a FrameLog, or frames captured from a live bus."""

from __future__ import annotations

import re
import threading
import time

import can
import pytest
from logs_helpers import periodic_frames, write_log

from antishuffle.bus import open_bus
from antishuffle.timing import (
    TimingRequirementError,
    analyze,
    assert_cycle_time,
    assert_latency,
    assert_no_gaps,
    capture,
    load_log,
)


def test_a_clean_log_meets_every_requirement(tmp_path):
    path = write_log(tmp_path / "clean.blf", periodic_frames(cycles=100))
    assert_cycle_time(path, "ESC_WheelSpeedFront", period_ms=20, p99_dev_ms=0.01)
    assert_cycle_time(path, "ASC_TorqueComp", p99_dev_ms=0.01)           # DBC cycle time: 20 ms
    assert_cycle_time(path, "ASC_Status", period_ms=100, p99_dev_ms=0.01)
    assert_latency(path, trigger="ESC_WheelSpeedFront", response="ASC_TorqueComp", p99_ms=1.1, max_ms=1.1)
    assert_no_gaps(path)
    assert_no_gaps(path, ["ESC_WheelSpeedFront", "ASC_TorqueComp"])


def test_a_late_cycle_fails_the_cycle_time_with_its_frames_shown(tmp_path):
    frames = periodic_frames(cycles=60, jitter_s={30: 0.004})           # cycle 30 is 4 ms late
    with pytest.raises(TimingRequirementError) as failure:
        assert_cycle_time(frames, "ESC_WheelSpeedFront", period_ms=20, p99_dev_ms=1.0)
    text = str(failure.value)
    assert "ESC_WheelSpeedFront (0x111)" in text and "p99 |period - 20 ms|" in text
    # both periods around the late frame are shown, with positions, ids and timestamps
    assert "period 24.000 ms (+4.000 ms)" in text and "period 16.000 ms (-4.000 ms)" in text
    late = [m for m in frames if m.arbitration_id == 0x111][30]
    assert f"0x111 t={late.timestamp:.6f} s" in text
    assert "between them: #" in text and "0x110" in text                 # what else was on the bus
    assert isinstance(failure.value, AssertionError)
    assert failure.value.report.messages["ESC_WheelSpeedFront"].stats.count == 60


def test_a_drifting_sender_fails_on_its_mean_period():
    frames = periodic_frames(cycles=50, period_s=0.0205)
    with pytest.raises(TimingRequirementError, match=r"mean period 20\.500 ms is \+0\.500 ms off 20 ms"):
        assert_cycle_time(frames, "ESC_WheelSpeedFront", period_ms=20, p99_dev_ms=1.0)


def test_a_lost_frame_fails_no_gaps_with_the_gap_and_the_counter_jump():
    frames = periodic_frames(cycles=40, drop={("ESC_WheelSpeedFront", 12)})
    with pytest.raises(TimingRequirementError) as failure:
        assert_no_gaps(frames, "ESC_WheelSpeedFront")
    text = str(failure.value)
    assert "1 gaps > 1.5 cycles, 1 counter jumps" in text
    assert re.search(r"gap #\d+ 0x111 t=1000\.220200 s -> #\d+ 0x111 t=1000\.260200 s: 40\.000 ms", text), text
    assert "counter jump at" in text
    assert_no_gaps(frames, "ESC_WheelSpeedRear")                          # the others are fine


def test_slow_and_missing_answers_fail_the_latency(tmp_path):
    frames = periodic_frames(cycles=50, drop={("ASC_TorqueComp", 20)})
    slow = [m for m in frames if m.arbitration_id == 0x120][40]
    slow.timestamp += 0.008                                             # 9 ms after its trigger
    path = write_log(tmp_path / "slow.asc", sorted(frames, key=lambda m: m.timestamp))
    with pytest.raises(TimingRequirementError) as failure:
        assert_latency(path, trigger="ESC_WheelSpeedFront", response="ASC_TorqueComp", p99_ms=2.0, max_ms=5.0)
    text = str(failure.value)
    assert "1 of 50 triggers unanswered (allowed 0)" in text
    assert "max latency 9.000 ms > 5 ms allowed" in text
    assert ": 9.000 ms" in text and "unanswered triggers (first 1 of 1)" in text
    assert "no ASC_TorqueComp before #" in text
    assert_latency(path, p99_ms=9.5, max_unanswered=1)                  # the defaults: the ECU's pair


def test_skip_s_leaves_out_the_start_up(tmp_path):
    frames = periodic_frames(cycles=60, jitter_s={1: 0.006})
    with pytest.raises(TimingRequirementError):
        assert_cycle_time(frames, "ESC_WheelSpeedFront", p99_dev_ms=1.0)
    assert_cycle_time(frames, "ESC_WheelSpeedFront", p99_dev_ms=1.0, skip_s=0.05)


def test_a_message_absent_from_the_log_is_a_clear_failure():
    frames = [m for m in periodic_frames(cycles=10) if m.arbitration_id != 0x300]
    with pytest.raises(TimingRequirementError, match=r"no ASC_Status frames in .* \(messages present: ASC_TorqueComp"):
        assert_cycle_time(frames, "ASC_Status", p99_dev_ms=1.0)


def test_helpers_take_a_frame_log_and_the_report_is_reusable(tmp_path):
    log = load_log(write_log(tmp_path / "x.log", periodic_frames(cycles=20)))
    assert_cycle_time(log, "EMS_EngineData", p99_dev_ms=0.01)
    report = analyze(log)
    assert report.latency.stats.answered == 20
    assert report.to_json()["messages"]["EMS_EngineData"]["count"] == 20


def test_frames_captured_from_a_live_bus():
    """The same helpers on a list of can.Message received from a (virtual) bus; the bus
    stamps the frames, so the sender keeps a 20 ms schedule on absolute deadlines. How late
    the sender's thread woke up is measured in the same run: the bounds allow that much on
    a loaded machine, and not more."""
    channel = "timing-capture-test"
    cycles = 15
    sent = periodic_frames(cycles=cycles)
    lateness_s: list[float] = []
    with open_bus({"interface": "virtual", "channel": channel}) as rx, \
            open_bus({"interface": "virtual", "channel": channel}) as tx:
        def send_all() -> None:
            start = time.monotonic()
            for msg in sent:
                due = start + (msg.timestamp - sent[0].timestamp)
                time.sleep(max(0.0, due - time.monotonic()))
                lateness_s.append(max(0.0, time.monotonic() - due))
                tx.send(msg)

        sender = threading.Thread(target=send_all)
        sender.start()
        frames = capture(rx, count=len(sent), duration_s=5.0)
        sender.join()
    captured: list[can.Message] = list(frames)
    assert len(captured) == len(sent)
    assert [m.arbitration_id for m in captured] == [m.arbitration_id for m in sent]
    # a period is off by at most the difference of two wake-ups
    late_ms = 2.0 * max(lateness_s) * 1e3
    assert_cycle_time(captured, "ESC_WheelSpeedFront", period_ms=20, p99_dev_ms=1.0 + late_ms,
                      mean_tol_ms=0.5 + late_ms / (cycles - 1))
    assert_latency(captured, p99_ms=1.5 + late_ms)
    assert_no_gaps(captured, "ESC_WheelSpeedFront", gap_factor=1.5 + late_ms / 20.0)
