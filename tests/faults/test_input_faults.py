"""Every input fault: detected, reported with its code (status frame and telemetry), the
compensation ramps out within the envelope, and control resumes after the recovery time.

Scenario: the dry-asphalt tip-in (0.3 s); faults from 0.6 s to 1.2 s, while the controller
is compensating.  Lockstep over the virtual bus, so every run is deterministic.
"""

from __future__ import annotations

import numpy as np
import pytest

from antishuffle.bus import AscMode, FaultFlag
from fault_helpers import SAFE_MODES, assert_envelope, fault_run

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
    assert not any(flags & flag for ts, flags in fr.status if ts >= END_S + 0.25)


def test_random_loss_below_the_counter_tolerance_is_ridden_through(dry_tip_in, settings, tmp_path):
    """Single lost frames (counter step 2) are tolerated; two in a row are a counter error."""
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"drop:ESC_WheelSpeedRear:0.3@{ONSET_S}-{END_S}"])
    assert_envelope(fr, settings)
    flags = 0
    for _, f in fr.status:
        flags |= f
    in_fault = (fr.t_s >= ONSET_S) & (fr.t_s < END_S)
    if flags & FaultFlag.COUNTER_ERROR:   # a double loss happened: it must have ramped out then
        assert np.isin(fr.mode[in_fault], SAFE_MODES).any()
    assert np.all(fr.mode[fr.t_s >= END_S + 0.25] == AscMode.ACTIVE)


@pytest.mark.parametrize("fault", ["delay:ESC_WheelSpeedRear:10", "jitter:ESC_WheelSpeedRear:15"])
def test_short_delays_are_not_detectable_and_stay_safe(fault, dry_tip_in, settings, tmp_path):
    """A delay below the timeout leaves counter and timing checks nothing to see (the receiver
    has no sender time stamps): the ECU goes on controlling with inputs up to one period old.
    What must hold is the envelope, and that nothing is flagged falsely."""
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"{fault}@{ONSET_S}-{END_S}"])
    assert_envelope(fr, settings)
    assert fr.run.plant.unanswered == 0


def test_long_delay_is_detected_at_its_onset(dry_tip_in, settings, tmp_path):
    """A delay beyond the timeout opens a gap at its onset: a timeout, then the safe ramp."""
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"delay:ESC_WheelSpeedRear:100@{ONSET_S}-{END_S}"])
    assert_envelope(fr, settings)
    safe = np.flatnonzero((fr.t_s >= ONSET_S) & np.isin(fr.mode, SAFE_MODES))
    assert safe.size and fr.t_s[safe[0]] <= ONSET_S + TIMEOUT_S + 2 * CYCLE_S + 1e-9
    assert any(f & FaultFlag.ESC_WHEEL_SPEED_REAR_TIMEOUT for _, f in fr.status)
