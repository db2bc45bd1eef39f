"""The output envelope, checked on the frames that reached the bus: every ASC_TorqueComp
within the configured absolute and rate limits, and the frames of the safe state within its
ramp-out (read from the settings the run used, so a tightened limit is checked as it binds;
never hard-coded here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from antishuffle.bus import AscMode, load_database
from antishuffle.timing import decoded_frames
from ecu.envelope import TorqueEnvelope


def torque_lsb_nm() -> float:
    """One DBC step of ASC_TorqueComp.TorqueComp: a frame carries the limit to within it."""
    return float(load_database().get_message_by_name("ASC_TorqueComp").get_signal_by_name("TorqueComp").scale)


def assert_envelope(torque_nm, settings, t_s=None, modes=None) -> None:
    """Every compensation in ``torque_nm`` (frames in bus order) inside ``settings.envelope``:
    |T| <= max_abs_nm, |T_k - T_k-1| <= max_rate_nm_s * period (each to one DBC step); with
    the frames' ``modes``, a frame of the safe state (RAMP_OUT, SAFE) no further from the one
    before than the ramp-out's step."""
    torque = np.asarray(torque_nm, dtype=float)
    lsb = torque_lsb_nm()
    limit = settings.envelope.max_abs_nm + lsb / 2 + 1e-9
    over = np.flatnonzero(np.abs(torque) > limit)
    assert not over.size, f"|compensation| above {settings.envelope.max_abs_nm:g} Nm at frames {over[:5]}: {torque[over[:5]]}"
    step = settings.envelope.max_rate_nm_s * settings.period_s + lsb + 1e-9
    jumps = np.abs(np.diff(torque))
    bad = np.flatnonzero(jumps > step)
    where = bad if t_s is None else np.asarray(t_s)[1:][bad]
    assert not bad.size, (f"rate limit ({step:.3f} Nm per cycle) broken at {where[:5]}: "
                          f"jumps {jumps[bad[:5]]} Nm")
    if modes is not None:
        ramp_step = TorqueEnvelope.of(settings.envelope).ramp_out_rate_nm_s * settings.period_s + lsb + 1e-9
        steep = np.flatnonzero(np.isin(np.asarray(modes)[1:], (AscMode.RAMP_OUT, AscMode.SAFE)) & (jumps > ramp_step))
        where = steep if t_s is None else np.asarray(t_s)[1:][steep]
        assert not steep.size, (f"the safe state stepped faster than its ramp-out ({ramp_step:.3f} Nm per cycle) "
                                f"at {where[:5]}: jumps {jumps[steep[:5]]} Nm")


def assert_envelope_on_log(log: Path, settings) -> int:
    """``assert_envelope`` on every genuine (E2E-valid) ASC_TorqueComp of a log; returns how
    many frames were checked."""
    frames = decoded_frames(log, "ASC_TorqueComp")
    assert frames, f"no ASC_TorqueComp in {log}"
    assert_envelope([s["TorqueComp"] for _, s in frames], settings, [t for t, _ in frames])
    return len(frames)
