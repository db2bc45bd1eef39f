"""The engine module (plant) when the ECU's frames are missing, stale, fail E2E, or come
from a foreign sender: it applies the demand torque alone and counts it."""

from __future__ import annotations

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
