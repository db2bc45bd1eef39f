"""Every input fault: detected, reported with its code (status frame and telemetry), the
compensation ramps out within the envelope, and control resumes after the recovery time;
nothing is flagged where there is no fault (before the onset, after the recovery, and for
faults a receiver cannot see); single lost frames are ridden through, two in a row are not.

Scenario: the dry-asphalt tip-in (0.3 s); faults from 0.6 s to 1.2 s, while the controller
is compensating.  Lockstep over the virtual bus, so every run is deterministic.
"""

from __future__ import annotations

import numpy as np
import pytest

from antishuffle.bus import AscMode, FaultFlag
from fault_helpers import SAFE_MODES, assert_envelope, assert_nothing_flagged, counter_steps, fault_run

ONSET_S, END_S = 0.6, 1.2
CYCLE_S = 0.02
TIMEOUT_S = 3 * CYCLE_S

# fault -> (expected fault bit, longest time from onset to the safe mode)
CASES = {
    "drop:ESC_WheelSpeedRear": (FaultFlag.ESC_WHEEL_SPEED_REAR_TIMEOUT, TIMEOUT_S + 2 * CYCLE_S),
    "drop:EMS_EngineData": (FaultFlag.EMS_ENGINE_DATA_TIMEOUT, TIMEOUT_S + 2 * CYCLE_S),
    "corrupt:ESC_WheelSpeedFront:30": (FaultFlag.IMPLAUSIBLE_INPUT, CYCLE_S),
    "corrupt:EMS_EngineData:2000": (FaultFlag.IMPLAUSIBLE_INPUT, CYCLE_S),
    "corrupt_crc:EMS_EngineData": (FaultFlag.CRC_ERROR, CYCLE_S),
    # the trigger frame itself rejected: lockstep still runs the cycle (before: the ECU sent
    # nothing for the whole fault and flagged it after its end)
    "corrupt_crc:ESC_WheelSpeedFront": (FaultFlag.CRC_ERROR, CYCLE_S),
    "wrong_dlc:ESC_WheelSpeedFront": (FaultFlag.DLC_ERROR, CYCLE_S),
    "counter_repeat:ESC_WheelSpeedFront": (FaultFlag.COUNTER_ERROR, CYCLE_S),
    "out_of_range:ESC_WheelSpeedFront": (FaultFlag.OUT_OF_RANGE, CYCLE_S),
    "counter_repeat:ESC_WheelSpeedRear": (FaultFlag.COUNTER_ERROR, CYCLE_S),
    "counter_skip:ESC_WheelSpeedRear": (FaultFlag.COUNTER_ERROR, CYCLE_S),
    "duplicate:ESC_WheelSpeedRear": (FaultFlag.COUNTER_ERROR, CYCLE_S),
    "reorder:ESC_WheelSpeedRear": (FaultFlag.COUNTER_ERROR, 2 * CYCLE_S),
    "wrong_dlc:EMS_EngineData": (FaultFlag.DLC_ERROR, CYCLE_S),
    "out_of_range:EMS_EngineData": (FaultFlag.OUT_OF_RANGE, CYCLE_S),
    "stuck:ESC_WheelSpeedFront": (FaultFlag.STUCK_INPUT, 11 * CYCLE_S),   # 10 repeats: see README
    "babble:*:200": (FaultFlag.BUS_BABBLE, CYCLE_S),
    "foreign:ASC_TorqueComp:150": (FaultFlag.FOREIGN_SENDER, CYCLE_S),
}


@pytest.mark.parametrize("fault", list(CASES))
def test_input_fault(fault, dry_tip_in, settings, tmp_path):
    flag, detect_within_s = CASES[fault]
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"{fault}@{ONSET_S}-{END_S}"])
    assert fr.run.plant.unanswered == 0 and fr.run.plant.cycles == 120
    assert_envelope(fr, settings)
    t, mode, torque = fr.t_s, fr.mode, fr.torque_nm
    assert np.all(np.isin(mode[t < ONSET_S - 1e-9][-10:], [AscMode.ACTIVE])), "not active before the fault"
    assert abs(torque[(t > ONSET_S - 0.1) & (t < ONSET_S)]).max() > 1.0, "nothing to ramp out"
    # detected: the first safe-mode frame after the onset
    safe = np.flatnonzero((t >= ONSET_S - 1e-9) & np.isin(mode, SAFE_MODES))
    assert safe.size, "never left ACTIVE"
    detected_s = t[safe[0]]
    assert detected_s <= ONSET_S + detect_within_s + 1e-9, f"detected after {detected_s - ONSET_S:.3f} s"
    # the compensation ramps to zero (never away from it) while the fault lasts
    during = (t >= detected_s) & (t < END_S)
    assert np.all(np.abs(torque[during][1:]) <= np.abs(torque[during][:-1]) + 1e-9)
    assert np.all(np.isin(mode[during], SAFE_MODES))
    # reported with its code: status frames and telemetry
    assert any(flags & flag for ts, flags in fr.status if ONSET_S <= ts <= END_S + 0.1), fr.status
    names = {name for s in fr.telemetry.telemetry if ONSET_S <= s["t_s"] <= END_S + 0.02 for name in s["faults"]}
    assert flag.name in names, names
    # resumes after the recovery time once the inputs are valid again
    recovered = (t >= END_S + settings.period_s * 4 + 0.1 + 0.05)
    assert np.all(mode[recovered] == AscMode.ACTIVE), mode[recovered][:20]
    # nothing flagged where there is no fault: before the onset, and once the recovery is over
    # (a status frame reports what happened in its 100 ms, telemetry the cycle it belongs to)
    assert_nothing_flagged(fr, before_s=ONSET_S, after_s=END_S + settings.period_s * 4 + 0.1 + 0.1)


def test_single_lost_frames_are_ridden_through(dry_tip_in, settings, tmp_path):
    """Every third ESC_WheelSpeedRear frame lost during the tip-in: each loss is a counter
    step of 2, which E2E tolerates; no fault is flagged and control never leaves ACTIVE."""
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"drop_nth:ESC_WheelSpeedRear:3@{ONSET_S}-{END_S}"])
    assert_envelope(fr, settings)
    steps = counter_steps(fr.log, "ESC_WheelSpeedRear")
    lost = [t for t, step in steps if step != 1]
    assert len(lost) >= 9 and all(step in (1, 2) for _, step in steps), steps      # the losses happened, singly
    assert np.all(fr.mode == AscMode.ACTIVE) and abs(fr.torque_nm[fr.t_s > ONSET_S]).max() > 1.0
    assert_nothing_flagged(fr)


def test_two_lost_frames_in_a_row_are_detected(dry_tip_in, settings, tmp_path):
    """Two consecutive ESC_WheelSpeedRear frames lost: a counter step of 3, a counter error
    (and, 60 ms without the message, its timeout) within one cycle; the ramp-out follows."""
    fr = fault_run(dry_tip_in, settings, tmp_path, ["drop:ESC_WheelSpeedRear@0.8-0.84"])
    assert_envelope(fr, settings)
    steps = counter_steps(fr.log, "ESC_WheelSpeedRear")
    (t_after, step), = [(t, step) for t, step in steps if step != 1]
    assert step == 3
    safe = fr.t_s[np.isin(fr.mode, SAFE_MODES)]
    assert safe.size and t_after - 1e-9 <= safe[0] <= t_after + CYCLE_S + 1e-9
    assert any(flags & FaultFlag.COUNTER_ERROR for _, flags in fr.status)
    assert_nothing_flagged(fr, before_s=0.8, after_s=t_after + settings.period_s * 4 + 0.1 + 0.1)


def test_random_loss_is_judged_by_what_was_lost(dry_tip_in, settings, tmp_path):
    """30 % random loss (the fault layer's fixed seed): whatever pattern it makes, every
    double loss is a counter error with the ramp-out in the next cycle, and only then; a
    run of single losses flags nothing."""
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"drop:ESC_WheelSpeedRear:0.3@{ONSET_S}-{END_S}"])
    assert_envelope(fr, settings)
    steps = counter_steps(fr.log, "ESC_WheelSpeedRear")
    assert any(step != 1 for _, step in steps), "no frame was lost"
    doubles = [t for t, step in steps if step >= 3]
    if not doubles:
        assert np.all(fr.mode == AscMode.ACTIVE)
        assert_nothing_flagged(fr)
    for t in doubles:
        after = fr.mode[(fr.t_s >= t - 1e-9) & (fr.t_s <= t + CYCLE_S + 1e-9)]
        assert np.isin(after, SAFE_MODES).any(), f"double loss before t = {t:.2f} s not answered"
    if doubles:
        assert any(flags & FaultFlag.COUNTER_ERROR for _, flags in fr.status)
        assert_nothing_flagged(fr, before_s=ONSET_S)
    assert np.all(fr.mode[fr.t_s >= END_S + 0.25] == AscMode.ACTIVE)


@pytest.mark.parametrize("fault", ["delay:ESC_WheelSpeedRear:10", "jitter:ESC_WheelSpeedRear:15"])
def test_short_delays_are_not_detectable_and_stay_safe(fault, dry_tip_in, settings, tmp_path):
    """A delay below the timeout leaves counter and timing checks nothing to see (the receiver
    has no sender time stamps): the ECU goes on controlling with inputs up to one period old.
    What must hold is the envelope, and that nothing is flagged falsely."""
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"{fault}@{ONSET_S}-{END_S}"])
    assert_envelope(fr, settings)
    assert fr.run.plant.unanswered == 0
    assert sum(fr.run.plant.faults_injected.values()) >= 25, fr.run.plant.faults_injected   # it acted
    assert np.all(fr.mode == AscMode.ACTIVE)
    assert_nothing_flagged(fr)


def test_long_delay_is_detected_at_its_onset(dry_tip_in, settings, tmp_path):
    """A delay beyond the timeout opens a gap at its onset: a timeout, then the safe ramp."""
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"delay:ESC_WheelSpeedRear:100@{ONSET_S}-{END_S}"])
    assert_envelope(fr, settings)
    safe = np.flatnonzero((fr.t_s >= ONSET_S) & np.isin(fr.mode, SAFE_MODES))
    assert safe.size and fr.t_s[safe[0]] <= ONSET_S + TIMEOUT_S + 2 * CYCLE_S + 1e-9
    assert any(f & FaultFlag.ESC_WHEEL_SPEED_REAR_TIMEOUT for _, f in fr.status)
