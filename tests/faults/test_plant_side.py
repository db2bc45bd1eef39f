"""The engine module (plant) when the ECU's frames are missing, stale, fail E2E, or come
from a foreign sender: it applies the demand torque alone and counts it."""

from __future__ import annotations

import time

import numpy as np
import pytest

from fault_helpers import assert_envelope, fault_run

ONSET_S, END_S = 0.6, 1.2


def _applied(fr):
    tr = fr.run.trace
    return tr.t_s, tr.engine_torque_nm - tr.demand_torque_nm


@pytest.mark.parametrize("fault, rejected", [
    ("drop:ASC_TorqueComp", None),                 # missing
    ("counter_repeat:ASC_TorqueComp", "COUNTER_REPEATED"),   # stale: the same frame again
    ("corrupt_crc:ASC_TorqueComp", "CRC_ERROR"),   # fails E2E
])
def test_plant_falls_back_to_the_demand(fault, rejected, dry_tip_in, settings, tmp_path):
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"{fault}@{ONSET_S}-{END_S}"])
    t, applied = _applied(fr)
    timeout_s = 3 * settings.period_s
    window = (t >= ONSET_S + timeout_s + 2 * settings.period_s) & (t < END_S)
    assert np.all(applied[window] == 0.0), "compensation applied from an invalid ECU frame"
    cycles = round((END_S - ONSET_S) / settings.period_s)
    assert cycles - 5 <= fr.run.plant.fallback_cycles <= cycles + 1
    if rejected:
        assert fr.run.plant.rejected_frames.get(rejected, 0) >= cycles - 1
    # before and after the fault the compensation is applied again
    assert np.abs(applied[(t > 0.35) & (t < ONSET_S)]).max() > 1.0
    assert np.abs(applied[(t > END_S + 0.2) & (t < 2.4)]).max() > 0.1


def test_foreign_sender_is_rejected(dry_tip_in, settings, tmp_path):
    fr = fault_run(dry_tip_in, settings, tmp_path, [f"foreign:ASC_TorqueComp:150@{ONSET_S}-{END_S}"])
    t, applied = _applied(fr)
    assert fr.run.plant.rejected_frames.get("CRC_ERROR", 0) >= 25
    assert np.abs(applied).max() <= settings.envelope.max_abs_nm   # 150 Nm never applied
    assert_envelope(fr, settings)


def test_each_unanswered_period_is_recorded_with_its_monotonic_send_time(dry_tip_in, settings, tmp_path):
    """The plant keeps, beside the simulated start of each unanswered period, when on the
    monotonic clock it sent that period's frames (the soak sets these beside the machine's
    stalls), and writes them in its statistics."""
    before_s = time.monotonic()
    fr = fault_run(dry_tip_in, settings, tmp_path, ["drop:ESC_WheelSpeedFront@1.0-1.1"])
    after_s = time.monotonic()
    plant = fr.run.plant
    assert plant.unanswered == 5
    assert plant.unanswered_at_s == pytest.approx([1.0, 1.02, 1.04, 1.06, 1.08])
    sent = plant.unanswered_at_monotonic_s
    assert len(sent) == 5 and before_s < sent[0] and sent[-1] < after_s
    # lockstep waits answer_timeout_s (0.2 s here) for each missing answer before the next period
    assert all(b - a >= 0.2 for a, b in zip(sent, sent[1:]))
    assert plant.summary()["unanswered_at_monotonic_s"] == sent
