"""Lockstep behaves like realtime under faults (issue 12): a trigger frame that is received
but rejected still starts the cycle, which answers in the safe state and flags the fault; the
demo fails only on missing answers that no injected fault explains.

Before: with ``corrupt_crc:ESC_WheelSpeedFront@1.0-1.5`` the lockstep ECU sent nothing from
1.0 s to 1.5 s, flagged the fault at 1.62 s and the demo exited 1; realtime answered with
Active = 0 from the first faulty cycle.
"""

from __future__ import annotations

import dataclasses

import pytest

from antishuffle.apps.cli import main as cli_main
from antishuffle.bus import AscMode, FaultFlag
from antishuffle.faults import explains_missing_answer, parse_fault
from antishuffle.timing import decoded_frames
from fault_helpers import SAFE_MODES, assert_envelope, fault_run
from plant_sim.scenario import load_scenario

CYCLE_S = 0.02
ONSET_S, END_S = 1.0, 1.5


@pytest.fixture(scope="module")
def paper_to_2s():
    return dataclasses.replace(load_scenario("paper"), duration_s=2.0)


def _frames(log):
    comps = decoded_frames(log, "ASC_TorqueComp", relative=True)
    status = decoded_frames(log, "ASC_Status", relative=True)
    return comps, status


def test_a_rejected_trigger_still_runs_the_lockstep_cycle(paper_to_2s, settings, tmp_path):
    """The issue's run: an ASC_TorqueComp with Active = 0 in every cycle of the fault window,
    ASC_Status flags the CRC error within 3 cycles, every period answered."""
    fr = fault_run(paper_to_2s, settings, tmp_path, [f"corrupt_crc:ESC_WheelSpeedFront@{ONSET_S}-{END_S}"])
    assert fr.run.plant.unanswered == 0 and fr.run.plant.cycles == 100
    assert_envelope(fr, settings)
    comps, status = _frames(fr.log)
    window = [(round(t / CYCLE_S), s) for t, s in comps if ONSET_S - 1e-9 <= t < END_S - 1e-9]
    assert [k for k, _ in window] == list(range(round(ONSET_S / CYCLE_S), round(END_S / CYCLE_S)))   # every cycle
    assert all(s["Mode"] in SAFE_MODES for _, s in window)
    # Active = 1 only while a compensation ramps out (the engine must apply the ramp); in this
    # run the compensation at the onset is below one ramp step, so it is 0 from the first cycle
    assert all(s["Active"] == 0 or s["Mode"] == AscMode.RAMP_OUT for _, s in window)
    assert all(s["Active"] == 0 for _, s in window)
    flagged = [t for t, s in status if int(s["FaultFlags"]) & FaultFlag.CRC_ERROR and t >= ONSET_S - 1e-9]
    assert flagged and flagged[0] <= ONSET_S + 3 * CYCLE_S + 1e-9, flagged[:3]
    assert all(flags == 0 for t, flags in fr.status if t < ONSET_S - 1e-9)


def test_the_demo_exits_0_when_only_the_injected_fault_cost_answers(tmp_path, capsys):
    rc = cli_main(["demo", "--controller", "alqt", "--scenario", "paper", "--no-plots", "--out", str(tmp_path),
                   "--fault", f"drop:ESC_WheelSpeedFront@{ONSET_S}-{END_S}"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "25 periods unanswered: 25 while an injected fault took the trigger or the answer, 0 without one" in out


def test_a_missing_answer_no_fault_explains_fails():
    """Explained: a fault on the answer's path (trigger, ASC_TorqueComp, every frame) acting
    at that period or up to two periods before; not: another message, or outside the window."""
    assert explains_missing_answer(parse_fault("drop:ESC_WheelSpeedFront@1-1.5"), 1.2, CYCLE_S)
    assert explains_missing_answer(parse_fault("drop:ASC_TorqueComp@1-1.5"), 1.52, CYCLE_S)
    assert explains_missing_answer(parse_fault("silence:*@1-1.5"), 1.0, CYCLE_S)
    assert not explains_missing_answer(parse_fault("drop:ESC_WheelSpeedFront@1-1.5"), 1.6, CYCLE_S)
    assert not explains_missing_answer(parse_fault("drop:ESC_WheelSpeedFront@1-1.5"), 0.98, CYCLE_S)
    assert not explains_missing_answer(parse_fault("drop:EMS_EngineData@1-1.5"), 1.2, CYCLE_S)
    assert not explains_missing_answer(parse_fault("babble:*@1-1.5"), 1.2, CYCLE_S)
