"""The output envelope is applied last, to every ASC_TorqueComp the ECU sends: in a cycle, in
the safe state and on stop, where the compensation ramps out cycle by cycle before the final
0 Nm / Mode OFF frame (issue 12: the safe state and the stop dropped it in one step)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from antishuffle.apps.replay import replay
from antishuffle.bus import AscMode, load_database
from antishuffle.timing import load_log
from ecu.envelope import MIN_RAMP_OUT_S, TorqueEnvelope

DATABASE = load_database()
GOLDEN_LOG = Path(__file__).resolve().parents[1] / "data" / "golden-alqt.blf"   # a lockstep demo run


def _decoded(sent):
    return [(f, DATABASE.decode_message(f.message.arbitration_id, bytes(f.message.data), decode_choices=False))
            for f in sent if f.message.arbitration_id == DATABASE.get_message_by_name("ASC_TorqueComp").frame_id]


@pytest.mark.parametrize("stop_s", [0.27, 1.87])   # at the counter-torque of the dry and the wet tip-in
def test_a_stop_ramps_out_cycle_by_cycle_then_sends_the_final_frame(settings, stop_s):
    log = list(load_log(GOLDEN_LOG))
    frames = [m for m in log if m.timestamp - log[0].timestamp < stop_s]
    result = replay(frames)
    comps = _decoded(result.sent)
    running = [s for f, s in comps if not f.final]
    stop = [s for f, s in comps if f.final]
    start_nm = running[-1]["TorqueComp"]
    envelope = TorqueEnvelope.of(settings.envelope)
    step = envelope.ramp_out_rate_nm_s * settings.period_s
    assert abs(start_nm) > 3 * step, "nothing to ramp out"
    torque = np.array([start_nm] + [s["TorqueComp"] for s in stop])
    drops = -np.sign(start_nm) * np.diff(torque)
    # every frame a step of the ramp toward 0 (to one DBC step of 0.05 Nm), none beyond it
    assert np.all(drops > 0.0) and np.all(drops <= step + 0.05 + 1e-9), torque
    assert np.allclose(drops[:-1], step, atol=0.05 + 1e-9)
    assert [s["Mode"] for s in stop[:-1]] == [AscMode.RAMP_OUT] * (len(stop) - 1)
    assert all(s["Active"] == 1 for s in stop[:-1])
    assert (stop[-1]["Mode"], stop[-1]["Active"], stop[-1]["TorqueComp"]) == (AscMode.OFF, 0, 0.0)
    assert len(stop) == int(np.ceil(abs(start_nm) / step - 1e-6))        # one frame per period


def test_the_configured_ramp_out_takes_at_least_100_ms_from_full_scale(settings):
    envelope = TorqueEnvelope.of(settings.envelope)
    cycles = np.ceil(envelope.max_abs_nm / (envelope.ramp_out_rate_nm_s * settings.period_s) - 1e-9)
    assert cycles * settings.period_s >= MIN_RAMP_OUT_S
    assert envelope.ramp_out_rate_nm_s < envelope.max_rate_nm_s   # slower than the normal rate limit
