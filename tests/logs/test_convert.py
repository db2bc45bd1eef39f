"""`antishuffle convert`: the demo's BLF to MF4 decodes with asammdf's extract_bus_logging (the
DBC taken from the MF4's own attachment) to the same ASC_TorqueComp as cantools on the BLF;
every format round-trips the frames."""

from __future__ import annotations

import shutil

import asammdf          # in the test extras (pip install -e '.[test]'): CI runs the MF4 round trip
import can
import cantools
import numpy as np
import pytest
from logs_helpers import GOLDEN_LOG, odd_frames, run_cli, write_log

from antishuffle.bus import find_dbc_path
from antishuffle.buslog import mf4_dbc
from antishuffle.apps.cli import main as cli_main
from antishuffle.timing.loading import load_log


# format -> timestamp resolution of the round trip [s] (the way back is a BLF: 10 ns).  MF4: python-can's
# writer stores times relative to the moment it was created, so a log in simulated time (from 0 s)
# keeps ~0.2 us of resolution (float64 at 1.8e9 s).
FORMATS = {".blf": 1e-7, ".asc": 1e-6, ".log": 1e-6, ".trc": 1e-4, ".csv": 1e-6, ".mf4": 1e-6}


def _frames(path):
    return load_log(path).messages


def test_demo_blf_to_mf4_decodes_to_the_same_torque_comp_with_asammdf(tmp_path):
    mf4 = tmp_path / "demo.mf4"
    assert cli_main(["convert", str(GOLDEN_LOG), str(mf4)]) == 0
    name, dbc_bytes = mf4_dbc(mf4)
    assert name == "antishuffle.dbc" and dbc_bytes == find_dbc_path().read_bytes()
    attached = tmp_path / name
    attached.write_bytes(dbc_bytes)
    with asammdf.MDF(str(mf4)) as mdf:
        decoded = mdf.extract_bus_logging({"CAN": [(str(attached), 0)]})
        names = [ch.name for group in decoded.groups for ch in group.channels]
        torque_name = next(n for n in names if n.split(".")[-1] == "TorqueComp")
        torque = decoded.get(torque_name)
    database = cantools.database.load_file(find_dbc_path(), strict=True)
    frame_id = database.get_message_by_name("ASC_TorqueComp").frame_id
    blf = [m for m in _frames(GOLDEN_LOG) if m.arbitration_id == frame_id]
    expected = np.array([database.decode_message(frame_id, m.data)["TorqueComp"] for m in blf])
    assert len(blf) == 150 and len(torque.samples) == len(expected)
    assert np.allclose(torque.samples, expected, rtol=0, atol=1e-9)
    relative = torque.timestamps - torque.timestamps[0]
    assert np.allclose(relative, [m.timestamp - blf[0].timestamp for m in blf], atol=1e-6)


@pytest.mark.parametrize("suffix", sorted(FORMATS))
def test_every_format_round_trips_the_frames(tmp_path, suffix):
    original = _frames(GOLDEN_LOG)
    middle = tmp_path / f"demo{suffix}"
    back = tmp_path / "back.blf"
    assert cli_main(["convert", str(GOLDEN_LOG), str(middle)]) == 0
    assert cli_main(["convert", str(middle), str(back)]) == 0
    copy = _frames(back)
    assert len(copy) == len(original)
    t0, c0 = original[0].timestamp, copy[0].timestamp
    for a, b in zip(original, copy):
        assert (a.arbitration_id, a.is_extended_id, bytes(a.data), a.dlc) == \
               (b.arbitration_id, b.is_extended_id, bytes(b.data), b.dlc)
        assert abs((a.timestamp - t0) - (b.timestamp - c0)) <= FORMATS[suffix] + 1e-9
        if suffix in (".blf", ".asc", ".trc", ".mf4"):
            assert a.is_rx == b.is_rx


def test_a_damaged_input_is_reported_and_what_was_read_is_kept(tmp_path, capsys):
    cut = tmp_path / "cut.blf"
    data = GOLDEN_LOG.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "cut.asc"
    assert cli_main(["convert", str(cut), str(out)]) == 1
    err = capsys.readouterr().err
    assert "cut.blf" in err and "frames read before" in err
    assert 0 < len(_frames(out)) < len(_frames(GOLDEN_LOG))


def _cut_mf4(tmp_path, *, keep):
    """The golden log converted to MF4 and cut after ``keep(mf4)`` bytes."""
    whole = tmp_path / "whole.mf4"
    assert cli_main(["convert", str(GOLDEN_LOG), str(whole)]) == 0
    with asammdf.MDF(str(whole)) as mdf:
        attachment_byte = mdf.header.first_attachment_addr   # the DBC, behind the frames' blocks
    cut = tmp_path / "cut.mf4"
    cut.write_bytes(whole.read_bytes()[: keep(attachment_byte)])
    return cut


def test_an_mf4_cut_in_its_blocks_is_one_line_without_asammdfs_tracebacks(tmp_path):
    # was: asammdf's "Exception ignored in: MDF4.__del__ ... AttributeError" traceback after the line
    cut = _cut_mf4(tmp_path, keep=lambda attachment_byte: attachment_byte // 2)
    out = tmp_path / "out.blf"
    result = run_cli(["convert", str(cut), str(out)])
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr == (f"antishuffle convert: no CAN frames in {cut}: damaged at byte {cut.stat().st_size}, "
                             "before the first frame: truncated: its blocks link past its end (bad header: seek "
                             "out of range)\n")
    assert not out.exists()


def test_an_mf4_cut_in_its_attachment_keeps_its_frames_and_says_the_dbc_is_lost(tmp_path):
    # was: asammdf's two IndexError tracebacks on stdout, then success (exit 0), the DBC lost unsaid
    cut = _cut_mf4(tmp_path, keep=lambda attachment_byte: attachment_byte + 100)
    out = tmp_path / "out.blf"
    result = run_cli(["convert", str(cut), str(out)])
    total = len(_frames(GOLDEN_LOG))
    assert result.returncode == 1
    assert result.stdout == f"antishuffle convert: {total} frames read from {cut}, {total} written to {out}\n"
    [line] = result.stderr.splitlines()
    assert line.startswith(f"antishuffle convert: {cut}: damaged at byte ")
    assert (f"truncated: the attachment its CAN channels reference (the DBC) is cut off at byte "
            f"{cut.stat().st_size}; the frames are intact" in line)
    assert [m.data for m in _frames(out)] == [m.data for m in _frames(GOLDEN_LOG)]


def test_bad_arguments_get_one_line_each(tmp_path, capsys):
    asc = tmp_path / "a.asc"
    shutil.copy(GOLDEN_LOG, tmp_path / "a.blf")
    assert cli_main(["convert", str(tmp_path / "a.blf"), str(tmp_path / "a.xyz")]) == 2
    assert cli_main(["convert", str(tmp_path / "missing.blf"), str(asc)]) == 2
    assert cli_main(["convert", str(tmp_path / "a.blf"), str(tmp_path / "a.blf")]) == 2                  # IN is OUT
    asc.write_text("")
    assert cli_main(["convert", str(tmp_path / "a.blf"), str(asc)]) == 2       # exists, no --force
    lines = [line for line in capsys.readouterr().err.splitlines() if line]
    assert len(lines) == 4 and all(line.startswith("antishuffle convert: ") for line in lines)
    assert "--force" in lines[-1]


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_a_frame_stamped_before_the_first_keeps_its_time(tmp_path, suffix):
    # ASC and BLF count time from their start, and python-can's writers start at the first frame
    # (then ASC wrote the earlier frame's raw epoch, BLF moved it to the start); the sub-ms
    # stamps check that date + offset is each frame's time, not the date cut to the ms
    stamps_s = [1_700_000_100.0004, 1_700_000_099.5003, 1_700_000_100.5]
    original = write_log(tmp_path / "early.csv", [can.Message(timestamp=t, arbitration_id=0x111, data=bytes(8),
                                                              is_extended_id=False) for t in stamps_s])
    out = tmp_path / f"early{suffix}"
    assert cli_main(["convert", str(original), str(out)]) == 0
    assert load_log(out).timestamps.tolist() == pytest.approx(stamps_s, abs=1e-6)


def test_gzip_compressed_logs_convert_both_ways(tmp_path):
    packed, back = tmp_path / "demo.log.gz", tmp_path / "back.blf"
    assert cli_main(["convert", str(GOLDEN_LOG), str(packed)]) == 0
    assert cli_main(["convert", str(packed), str(back)]) == 0
    assert len(_frames(back)) == len(_frames(GOLDEN_LOG))


def test_a_dbc_that_cantools_cannot_load_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.dbc"
    bad.write_text("not a DBC\n")
    out = tmp_path / "out.mf4"
    assert cli_main(["convert", str(GOLDEN_LOG), str(out), "--dbc", str(bad)]) == 2
    assert cli_main(["timing", str(GOLDEN_LOG), "--dbc", str(bad)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert [line.split(f"{bad}: ")[0] for line in lines] == ["antishuffle convert: ", "error: "], lines
    assert all("not a DBC file cantools can load" in line and "give --dbc a DBC file" in line for line in lines)
    assert not out.exists()


def test_frames_the_output_format_cannot_hold_are_counted_not_claimed(tmp_path, capsys):
    log = write_log(tmp_path / "odd.blf", odd_frames(t0=1000.0))       # 2 data, error, remote, FD
    out = tmp_path / "odd.trc"
    assert cli_main(["convert", str(log), str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == (
        f"antishuffle convert: 5 frames read from {log}, 2 written to {out}; not written: "
        "1 x 'TRCWriter: Logging error frames is not implemented'; "
        "1 x 'TRCWriter: Logging remote frames is not implemented'; "
        "1 x 'TRCWriter: Logging CAN FD is not implemented'")
    assert captured.err == ""                   # said once above, not once per frame
    assert len(_frames(out)) == 2
