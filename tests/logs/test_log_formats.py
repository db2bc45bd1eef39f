"""Logs of every format python-can writes, files written by other tools, odd frames, and
damaged files: read without crashing, unknown ids reported, damage named with its position."""

from __future__ import annotations

import json
import shutil
from datetime import datetime

import can
import pytest
from logs_helpers import READABLE_FORMATS, odd_frames, periodic_frames, write_log

from antishuffle.apps.cli import main as cli_main
from antishuffle.timing import LogReadError, analyze, load_log

CYCLES = 50


def _frames() -> list[can.Message]:
    return periodic_frames(cycles=CYCLES) + odd_frames(1000.0 + CYCLES * 0.02)


# what each writer keeps of the odd frames (docs/platform-notes.md: TRC drops remote, FD and error
# frames; CSV and SQLite store an FD frame as a classic one)
KEEPS = {".blf": (1, 1, 1), ".asc": (1, 1, 1), ".log": (1, 1, 1), ".trc": (0, 0, 0),
         ".csv": (1, 1, 0), ".db": (1, 1, 0)}


@pytest.mark.parametrize("suffix", READABLE_FORMATS)
def test_every_python_can_format_reads_back_with_the_same_timing(tmp_path, suffix):
    path = write_log(tmp_path / f"bus{suffix}", _frames())
    report = analyze(load_log(path))
    data = report.to_json()
    errors, remotes, fds = KEEPS[suffix]
    assert (data["error_frames"], data["remote_frames"], data["fd_frames"]) == (errors, remotes, fds)
    for name in ("EMS_EngineData", "ESC_WheelSpeedRear", "ESC_WheelSpeedFront", "ASC_TorqueComp"):
        m = data["messages"][name]
        assert m["count"] == CYCLES
        assert m["mean_period_ms"] == pytest.approx(20.0, abs=1e-3)
        assert m["p99_dev_ms"] < 1e-3                     # text formats keep microseconds
        assert (m["gaps"], m["counter_jumps"], m["crc_errors"], m["dlc_errors"]) == (0, 0, 0, 0)
    assert data["latency"]["answered"] == CYCLES and data["latency"]["p50_ms"] == pytest.approx(1.0, abs=1e-3)
    # ids the DBC does not know are reported, never fatal
    assert {"0x7A1", "0x18FEF100"} <= set(data["unknown_ids"])
    assert data["messages"]["0x7A1"]["known"] is False and data["messages"]["0x7A1"]["crc_errors"] is None


@pytest.mark.parametrize("suffix", READABLE_FORMATS)
def test_the_timing_command_on_every_format(tmp_path, suffix, capsys):
    path = write_log(tmp_path / f"bus{suffix}", _frames())
    out_json = tmp_path / "timing.json"
    assert cli_main(["timing", str(path), "--json", str(out_json)]) == 0
    screen = capsys.readouterr().out
    assert "ESC_WheelSpeedFront  0x111" in screen and "ids not in the DBC: " in screen
    assert "50 of 50 triggers answered" in screen
    data = json.loads(out_json.read_text())
    assert set(data) >= {"messages", "latency"}
    assert set(data["messages"]["ASC_TorqueComp"]) >= {"id", "count", "mean_period_ms", "std_ms", "p99_dev_ms",
                                                        "gaps", "counter_jumps", "crc_errors"}
    assert set(data["latency"]) >= {"p50_ms", "p99_ms", "max_ms", "unanswered"}


def test_mf4_when_its_extra_is_installed(tmp_path):
    import asammdf  # noqa: F401 - in the test extras: CI writes and reads MF4
    path = write_log(tmp_path / "bus.mf4", periodic_frames(cycles=CYCLES))
    assert analyze(path).messages["ESC_WheelSpeedFront"].stats.count == CYCLES


def test_frames_of_a_corrupted_crc_and_a_wrong_length_are_counted(tmp_path):
    frames = periodic_frames(cycles=20)
    fronts = [m for m in frames if m.arbitration_id == 0x111]
    fronts[5].data[3] ^= 0x40                             # payload changed: CRC fails
    fronts[9].data = fronts[9].data[:6]                   # 6 bytes instead of 8
    fronts[9].dlc = 6
    m = analyze(write_log(tmp_path / "bad.blf", frames)).to_json()["messages"]["ESC_WheelSpeedFront"]
    assert (m["crc_errors"], m["dlc_errors"]) == (1, 1)
    assert m["counter_jumps"] == 2                        # the two frames are missing from the sequence
    assert m["count"] == 20 and m["gaps"] == 0            # still on time


ASC_BODY = [  # (time s, id, data): three ESC_WheelSpeedFront frames 20 ms apart, counters 0..2
    (0.1000, "111", "63 00 E4 0C E4 0C 00 00"),
    (0.1200, "111", "3E 01 E4 0C E4 0C 00 00"),
    (0.1400, "111", "D9 02 E4 0C E4 0C 00 00"),
]


# hour 00 of a 12-hour clock: a date python-can cannot parse, so the times stay offsets
UNPARSABLE_DATE = "Thu Jan  1 00:16:40.123 am 1970"


def _asc(header_times: str, times: list[float], date: str = UNPARSABLE_DATE) -> str:
    lines = [f"date {date}", f"base hex  timestamps {header_times}",
             "internal events logged", "// version 9.0.0", f"Begin Triggerblock {date}",
             "   0.000000 Start of measurement"]
    for stamp, (_, frame_id, data) in zip(times, ASC_BODY):
        lines.append(f"{stamp:11.6f} 1  {frame_id:<15} Rx   d 8 {data}")
    lines.append("End TriggerBlock")
    return "\n".join(lines) + "\n"


def test_asc_with_absolute_and_with_relative_timestamps(tmp_path):
    absolute = tmp_path / "absolute.asc"
    absolute.write_text(_asc("absolute", [t for t, _, _ in ASC_BODY]))
    relative = tmp_path / "relative.asc"                # each time is the delta to the previous one
    relative.write_text(_asc("relative", [0.1, 0.02, 0.02]))
    for path in (absolute, relative):
        log = load_log(path)
        assert log.timestamps.tolist() == pytest.approx([0.1, 0.12, 0.14])
        s = analyze(log).messages["ESC_WheelSpeedFront"]
        assert s.stats.mean_period_ms == pytest.approx(20.0) and s.bad_crc_positions.size == 0


def test_a_dated_asc_keeps_its_true_times_through_convert(tmp_path):
    # python-can reads and writes an ASC date in local time
    start_s = datetime(2023, 11, 14, 10, 13, 20, 100000).timestamp()
    offsets_s = [t for t, _, _ in ASC_BODY]
    for header_times, times in (("absolute", offsets_s), ("relative", [0.1, 0.02, 0.02])):
        asc = tmp_path / f"{header_times}.asc"
        asc.write_text(_asc(header_times, times, date="Tue Nov 14 10:13:20.100 am 2023"))
        candump = tmp_path / f"{header_times}.log"
        assert cli_main(["convert", str(asc), str(candump)]) == 0
        for log in (load_log(asc), load_log(candump)):
            assert log.timestamps.tolist() == pytest.approx([start_s + t for t in offsets_s], abs=1e-6)


@pytest.mark.parametrize("suffix", ["_C", "_9 T", "_f R"])
def test_a_candump_line_with_a_raw_classic_dlc_reads_as_8_bytes(tmp_path, suffix):
    # candump -L -8 writes a classic frame's DLC of 9..15 (8 bytes) as "#<data>_<dlc>"; can-utils'
    # log2asc reads it as 8 bytes.  Was: "damaged at line 21: ValueError: invalid literal for int()
    # with base 16: '_C'", reading stopped there
    frames = periodic_frames(cycles=10)
    good = write_log(tmp_path / "bus.log", frames)
    lines = good.read_text().splitlines()
    stamp, channel, frame = lines[20].split()[:3]
    lines[20] = f"{stamp} {channel} {frame}{suffix}"
    raw = tmp_path / "raw-dlc.log"
    raw.write_text("\n".join(lines) + "\n")
    read = load_log(raw).messages
    assert [(m.arbitration_id, bytes(m.data), m.dlc) for m in read] == \
        [(m.arbitration_id, bytes(m.data), 8) for m in frames]
    assert read[20].is_rx == (suffix[-1] != "T")


def test_an_unknown_extension_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "bus.xyz"
    path.write_text("nothing")
    with pytest.raises(ValueError, match=r"bus\.xyz.*No read support"):
        load_log(path)
    assert cli_main(["timing", str(path)]) == 2
    assert "bus.xyz" in capsys.readouterr().err


# -- damaged files ------------------------------------------------------------------------

def _cut(path, fraction: float, extra: int = 7):
    data = path.read_bytes()
    cut = path.with_name("cut-" + path.name)
    cut.write_bytes(data[:int(len(data) * fraction) + extra])
    return cut


def _garbage_line(path):
    lines = path.read_bytes().split(b"\n")
    lines[len(lines) // 2] = b"(12.5) can0 1#zz \xff\xfe"
    bad = path.with_name("bad-" + path.name)
    bad.write_bytes(b"\n".join(lines))
    return bad


def _unfinished_blf(path):
    writer = can.BLFWriter(str(path.with_name("open.blf")), max_container_size=4096)
    for msg in periodic_frames(cycles=100):
        writer.on_message_received(msg)
    writer.file.flush()                                   # a writer killed before stop()
    copy = path.with_name("killed.blf")
    shutil.copy(path.with_name("open.blf"), copy)
    writer.stop()
    return copy


def _unfinished_asc(path):
    writer = can.ASCWriter(str(path.with_name("open.asc")))
    for msg in periodic_frames(cycles=100):
        writer.on_message_received(msg)
    writer.file.flush()
    copy = path.with_name("killed.asc")
    shutil.copy(path.with_name("open.asc"), copy)
    writer.stop()
    return copy


DAMAGE = {
    "blf cut in half": (".blf", lambda p: _cut(p, 0.5), r"byte \d+: truncated: the BLF header says \d+ bytes"),
    "blf never stopped": (".blf", _unfinished_blf, r"byte 144: the BLF header was never finalized"),
    "blf bit rot": (".blf", lambda p: _flip(p, 300), r"byte 144: error: Error -3 while decompressing"),
    "asc cut mid-line": (".asc", lambda p: _cut(p, 0.5), r"line \d+: truncated: the last line is incomplete"),
    "asc never stopped": (".asc", _unfinished_asc, r"has no 'End TriggerBlock'"),
    "candump cut mid-line": (".log", lambda p: _cut(p, 0.5), r"line \d+: ValueError"),
    "candump garbage line": (".log", _garbage_line, r"line \d+: ValueError"),
    "trc cut mid-line": (".trc", lambda p: _cut(p, 0.5), r"line \d+: truncated: the last line is incomplete"),
    "csv cut mid-line": (".csv", lambda p: _cut(p, 0.5), r"line \d+: ValueError: not enough values"),
    "sqlite cut": (".db", lambda p: _cut(p, 0.5, 0), r"frame 1: DatabaseError"),
}


def _flip(path, offset: int):
    data = bytearray(path.read_bytes())
    data[offset:offset + 16] = bytes(16)
    bad = path.with_name("rot-" + path.name)
    bad.write_bytes(bytes(data))
    return bad


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_damage_names_the_file_and_position_and_keeps_what_was_read(tmp_path, case, capsys):
    suffix, damage, pattern = DAMAGE[case]
    good = write_log(tmp_path / f"bus{suffix}", periodic_frames(cycles=200))
    bad = damage(good)
    with pytest.raises(LogReadError, match=pattern) as failure:
        load_log(bad)
    error = failure.value
    assert str(bad) in str(error) and error.path == bad
    assert error.position in str(error) and "frames read before" in str(error)
    partial = error.partial
    if case not in ("blf bit rot", "sqlite cut"):        # those lose their one container / page
        assert 0 < len(partial) <= 800
        # what was read is intact: E2E-correct frames on their 20 ms schedule
        front = analyze(partial).to_json()["messages"]["ESC_WheelSpeedFront"]
        assert front["crc_errors"] == 0 and front["gaps"] == 0
    # the command reports what was read, then the damage, and exits 1
    assert cli_main(["timing", str(bad)]) == 1
    captured = capsys.readouterr()
    assert f"{bad}: {len(partial)} frames" in captured.out and "DAMAGED: " in captured.out
    assert error.position in captured.out and str(bad) in captured.err
    # the damage once, not once per stream
    assert (captured.out + captured.err).count(str(error)) == 1
