"""Damaged time stamps are reported, with count and first position, by ``analyze``, by the
``antishuffle timing`` command (table, JSON, exit status) and by ``assert_no_stamp_damage``;
a clean log reports none.  The damage is that of a logger with two clocks: an answer
stamped before its trigger, a log that goes back in time, a burst of frames with one stamp."""

from __future__ import annotations

import json

import pytest
from logs_helpers import periodic_frames, write_log

from antishuffle.apps.cli import main as cli_main
from antishuffle.timing import TimingRequirementError, analyze, assert_no_stamp_damage

FRONT, COMP = 0x111, 0x120


def _with_damage():
    """A clean 40-cycle log, then: the answer of cycle 10 stamped 0.5 ms before its trigger
    (it stays after it in the log), and cycle 20's answer repeated with its stamp."""
    frames = periodic_frames(cycles=40)
    comps = [i for i, m in enumerate(frames) if m.arbitration_id == COMP]
    fronts = [i for i, m in enumerate(frames) if m.arbitration_id == FRONT]
    early = comps[10]
    frames[early].timestamp = frames[fronts[10]].timestamp - 0.0005
    twin = frames[comps[20]]
    repeated = type(twin)(timestamp=twin.timestamp, arbitration_id=twin.arbitration_id, data=twin.data,
                          is_extended_id=False, channel=0)
    frames.insert(comps[20] + 1, repeated)
    return frames, early, comps[20] + 1, fronts[10]


def test_a_clean_log_has_no_damage():
    report = analyze(periodic_frames(cycles=40))
    assert report.damage == [] and report.to_json()["damage"] == []
    assert report.to_json()["latency"]["negative"] == 0
    assert_no_stamp_damage(periodic_frames(cycles=40))


def test_each_kind_of_damage_is_counted_with_its_first_position():
    frames, early, repeated, trigger = _with_damage()
    report = analyze(frames)
    damage = {d.kind: d for d in report.damage}
    assert set(damage) == {"stamps_out_of_order", "repeated_stamps", "negative_latency"}
    # the early answer goes back in time against the trigger before it
    assert damage["stamps_out_of_order"].count == 1 and damage["stamps_out_of_order"].first_position == early
    assert damage["repeated_stamps"].count == 1 and damage["repeated_stamps"].first_position == repeated
    assert damage["negative_latency"].count == 1 and damage["negative_latency"].first_position == trigger
    assert "-0.500 ms" in damage["negative_latency"].text
    data = report.to_json()
    assert data["messages"]["ASC_TorqueComp"]["repeated_stamps"] == 1
    assert data["latency"]["negative"] == 1 and data["latency"]["min_ms"] == pytest.approx(-0.5)
    with pytest.raises(TimingRequirementError, match="stamped before their ESC_WheelSpeedFront"):
        assert_no_stamp_damage(frames)


def test_skip_s_leaves_the_start_up_out_and_keeps_file_positions():
    frames, early, repeated, trigger = _with_damage()
    start = frames[0].timestamp
    later = analyze(frames, skip_s=frames[early].timestamp - start + 0.001)
    assert [d.kind for d in later.damage] == ["repeated_stamps"]
    assert later.damage[0].first_position == repeated          # a position of the whole file
    assert later.to_json()["frames"] < len(frames)


def test_the_command_prints_each_damage_once_and_exits_1(tmp_path, capsys):
    frames, *_ = _with_damage()
    path = write_log(tmp_path / "bad.blf", frames)
    out = tmp_path / "t.json"
    assert cli_main(["timing", str(path), "--json", str(out)]) == 1
    captured = capsys.readouterr()
    report = json.loads(out.read_text())
    assert [d["kind"] for d in report["damage"]] == ["stamps_out_of_order", "repeated_stamps", "negative_latency"]
    for damage in report["damage"]:
        assert (captured.out + captured.err).count(damage["text"]) == 1
    assert captured.out.count("DAMAGED: ") == 3 and str(path) in captured.err
    # --skip-s past the damage: a clean report, exit 0
    skip = frames[-1].timestamp - frames[0].timestamp - 0.1
    assert cli_main(["timing", str(path), "--skip-s", f"{skip}"]) == 0
    assert "DAMAGED" not in capsys.readouterr().out
