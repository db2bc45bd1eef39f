"""The log commands refuse a file they must not or cannot use, before any work, with one
line naming the file and the fix: an output that is an input (it would be overwritten) or
another output, or one that cannot be written; an input without CAN frames, or (replay)
without a cycle to run."""

from __future__ import annotations

import gzip
import os
import shutil
from pathlib import Path

import asammdf          # in the test extras, as for test_convert.py
import numpy as np
import pytest
from logs_helpers import GOLDEN_LOG, write_log

from antishuffle.apps.cli import main as cli_main
from antishuffle.bus import load_database
from antishuffle.bus.contract import ECU_NODE, TRIGGER_MESSAGE
from antishuffle.bus.dbc import messages_sent_by
from antishuffle.timing import load_log

# each command with every output option; {log} is the input, {out} the clashing path
OVERWRITING_RUNS = {
    "convert": ["convert", "{log}", "{out}", "--force"],
    "replay --out": ["replay", "{log}", "--out", "{out}"],
    "replay --csv": ["replay", "{log}", "--csv", "{out}"],
    "replay --json": ["replay", "{log}", "--json", "{out}"],
    "timing --json": ["timing", "{log}", "--json", "{out}"],
    "timing --histogram": ["timing", "{log}", "--histogram", "{out}"],
}


def _aliases(log):
    """The input under other names: itself, through ./, a symlink, a hard link."""
    os.symlink(log, log.parent / "sym.blf")
    os.link(log, log.parent / "hard.blf")
    return [log, log.parent / "." / log.name, log.parent / "sym.blf", log.parent / "hard.blf"]


@pytest.mark.parametrize("run", sorted(OVERWRITING_RUNS))
def test_no_command_overwrites_its_input(tmp_path, capsys, run):
    log = tmp_path / "in.blf"
    shutil.copy(GOLDEN_LOG, log)
    original = log.read_bytes()
    for alias in _aliases(log):
        argv = [a.format(log=log, out=alias) for a in OVERWRITING_RUNS[run]]
        assert cli_main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "it would be overwritten; give" in err, err
        assert log.read_bytes() == original


def test_two_outputs_on_one_file_are_refused(tmp_path, capsys):
    both = tmp_path / "out.json"
    assert cli_main(["replay", str(GOLDEN_LOG), "--csv", str(both), "--json", str(both)]) == 2
    assert capsys.readouterr().err.strip() == (f"error: --json {both} is also --csv: one would overwrite "
                                               "the other; give --json another file")
    assert not both.exists()


def _signals_mf4(path):
    """An MF4 of measured signals, without a CAN bus-logging group."""
    t = np.arange(100) * 0.01
    with asammdf.MDF() as mdf:
        mdf.append([asammdf.Signal(np.sin(t), t, name="EngineSpeed", unit="rpm")])
        mdf.save(str(path), overwrite=True)


FRAMELESS = {
    "empty.log": lambda p: p.write_bytes(b""),
    "empty.asc": lambda p: p.write_bytes(b""),
    # its last "line" complete: no damage to report, just no line the ASC reader knows
    "blf-named.asc": lambda p: p.write_bytes(GOLDEN_LOG.read_bytes() + b"\n"),
    "header-only.csv": lambda p: p.write_text("timestamp,arbitration_id,extended,remote,error,dlc,data\n"),
    "signals.mf4": _signals_mf4,
}


@pytest.mark.parametrize("suffix", [".blf", ".mf4", ".asc", ".log", ".trc", ".csv"])
def test_an_empty_log_says_so_in_every_format(tmp_path, capsys, suffix):
    """Not a reader's words for 0 bytes ("unpack requires a buffer of 72 bytes", "magic
    header is b''"): the same line for every format."""
    log = tmp_path / f"empty{suffix}"
    log.write_bytes(b"")
    assert cli_main(["convert", str(log), str(tmp_path / "out.asc")]) == 2
    assert capsys.readouterr().err == f"antishuffle convert: no CAN frames in {log}: the file is empty\n"


@pytest.mark.parametrize("name", sorted(FRAMELESS))
def test_a_file_without_can_frames_is_an_error_not_an_empty_success(tmp_path, capsys, name):
    log = tmp_path / name
    FRAMELESS[name](log)
    out = tmp_path / "out.blf"
    for argv in (["convert", str(log), str(out)], ["timing", str(log)], ["replay", str(log), "--out", str(out)]):
        assert cli_main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"no CAN frames in {log}: " in err, err
        assert not out.exists()


def test_convert_writes_nothing_when_the_damage_comes_before_the_first_frame(tmp_path, capsys):
    whole = write_log(tmp_path / "whole.asc", load_log(GOLDEN_LOG).messages)
    text = whole.read_bytes()
    log = tmp_path / "cut.asc"                   # cut inside its first frame's line: a truncated last line
    log.write_bytes(text[: text.index(b" Tx ") + 10])
    out = tmp_path / "out.blf"
    assert cli_main(["convert", str(log), str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"antishuffle convert: no CAN frames in {log}: damaged at line ") and \
        "before the first frame: truncated" in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def _foreign_csv(path):
    path.write_text("time,id,data\n1.000,100,0102030405060708\n1.020,100,0102030405060708\n")


def _random_bytes(path):
    path.write_bytes(np.random.default_rng(7).integers(0, 256, 3000, dtype=np.uint8).tobytes())


def _as(source_suffix):
    """The golden log converted to ``source_suffix``, its bytes under the test's own name."""
    def make(path):
        source = path.with_name("source" + source_suffix)
        assert cli_main(["convert", str(GOLDEN_LOG), str(source)]) == 0
        path.write_bytes(source.read_bytes())
    return make


def _gzipped_asc(path):
    _as(".asc")(path)
    path.write_bytes(gzip.compress(path.read_bytes()))


# a log of one format under another's extension, and what it is told: it was (python-can's own
# words) "truncated: the last line is incomplete", "too many values to unpack (expected 3)",
# "bad header: BLFParseError: Unexpected file format", "not enough values to unpack (expected 7, got 1)"
WRONG_FORMATS = {
    "blf.asc": (lambda p: p.write_bytes(GOLDEN_LOG.read_bytes()),
                "it looks like a BLF file, not ASC text: rename it to blf.blf"),
    "mf4.log": (_as(".mf4"), "it looks like an MF4 file, not a candump log: rename it to mf4.mf4"),
    "asc.log": (_as(".asc"), "it looks like ASC text, not a candump log: rename it to asc.asc"),
    "candump.blf": (_as(".log"), "it looks like a candump log, not a BLF file: rename it to candump.log"),
    "db.csv": (_as(".db"), "it looks like an SQLite database, not python-can CSV: rename it to db.db"),
    "gzipped.asc": (_gzipped_asc, "it looks gzip-compressed, not ASC text: rename it to gzipped.asc.gz"),
    "foreign.csv": (_foreign_csv, "its header is 'time,id,data', not python-can's CSV header "
                                  "'timestamp,arbitration_id,extended,remote,error,dlc,data': python-can "
                                  "reads only its own CSV layout"),
    "text.mf4": (lambda p: p.write_text("not a log\n"),
                 "it is not an MF4 file (it does not begin with 'MDF     '): check the file and its extension"),
    "random.trc": (_random_bytes, "it holds binary data, not a PEAK TRC file: check the file and its "
                                  "extension (the binary logs are .blf, .mf4, .db)"),
}


@pytest.mark.parametrize("name", sorted(WRONG_FORMATS))
def test_a_log_of_another_format_is_told_by_its_content(tmp_path, capsys, name):
    log = tmp_path / name
    make, says = WRONG_FORMATS[name]
    make(log)
    out = tmp_path / "out.blf"
    for argv, prefix in ((["convert", str(log), str(out)], "antishuffle convert"), (["timing", str(log)], "error"),
                         (["replay", str(log), "--out", str(out)], "error")):
        assert cli_main(argv) == 2, argv
        assert capsys.readouterr().err == f"{prefix}: no CAN frames in {log}: {says}\n", argv
        assert not out.exists()


def test_replay_without_a_cycle_to_run_is_an_error(tmp_path, capsys):
    golden = load_log(GOLDEN_LOG).messages
    database = load_database()
    trigger = database.get_message_by_name(TRIGGER_MESSAGE).frame_id
    ecu_own = {m.frame_id for m in messages_sent_by(database, ECU_NODE)}
    no_trigger = write_log(tmp_path / "no-trigger.blf", [m for m in golden if m.arbitration_id != trigger])
    no_inputs = write_log(tmp_path / "ecu-only.blf", [m for m in golden if m.arbitration_id in ecu_own])
    out = tmp_path / "out.blf"
    for log, verdict in ((no_trigger, f"no ECU cycle to replay in {no_trigger}: "),
                         (no_inputs, f"no ECU input frames in {no_inputs}: ")):
        for pace in ("--fast", "--realtime"):
            assert cli_main(["replay", str(log), pace, "--out", str(out)]) == 2
            err = capsys.readouterr().err.strip()
            assert err.startswith(f"error: {verdict}") and len(err.splitlines()) == 1, err
            assert not out.exists()


def _directory(path):
    path.mkdir()
    return path


UNWRITABLE = {
    "below a file": (lambda tmp: tmp / "in.blf" / "out.blf", "in.blf is a file, not a directory; give "),
    "a directory": (lambda tmp: _directory(tmp / "out.blf"), "out.blf is a directory; give "),
    # root may write anywhere by permission; /proc still takes no new file
    "in /proc": (lambda tmp: Path("/proc/antishuffle-test.blf"), "cannot write it (No such file or directory); give "),
}


@pytest.mark.parametrize("place", sorted(UNWRITABLE))
@pytest.mark.parametrize("run", sorted(OVERWRITING_RUNS))
def test_an_output_that_cannot_be_written_is_one_line_before_the_work(tmp_path, capsys, run, place):
    if place == "in /proc" and not Path("/proc/self").exists():
        pytest.skip("no /proc here")
    log = tmp_path / "in.blf"
    shutil.copy(GOLDEN_LOG, log)
    where, says = UNWRITABLE[place]
    out = where(tmp_path)
    argv = [a.format(log=log, out=out) for a in OVERWRITING_RUNS[run]]
    assert cli_main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and says in err, err


def test_a_histogram_needs_an_image_extension(tmp_path, capsys):
    png = tmp_path / "hist.log"
    assert cli_main(["timing", str(GOLDEN_LOG), "--histogram", str(png)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: --histogram {png}: no image format '.log'; use one of ") and ".png" in err
    assert not png.exists()
