"""Both services over python-can's in-process virtual bus."""

from __future__ import annotations

import math

import numpy as np

from antishuffle.apps.bus_loop import run_over_bus
from antishuffle.apps.metrics import compute_metrics
from antishuffle.apps.report import run_result
from antishuffle.bus import AscMode, FaultFlag
from antishuffle.faults import parse_fault
from antishuffle.timing import decoded_frames
from envelope_check import assert_envelope
from service_helpers import assert_metrics_close


def test_lockstep_over_the_bus_reproduces_offline(settings, paper, offline_alqt, tmp_path):
    run = run_over_bus(paper, settings, "alqt", {"interface": "virtual", "channel": "t-lockstep"},
                       log_path=tmp_path / "bus.blf")
    assert run.plant.cycles == 500 and run.plant.answered == 500
    assert run.plant.unanswered == 0 and run.plant.fallback_cycles == 0
    assert run.ecu.cycles == 500 and run.ecu.timer_cycles == 0
    bus = run_result("alqt", "paper", compute_metrics(run.trace, settings.regimes))
    assert_metrics_close(bus, offline_alqt, rel=0.03)
    # The log holds every cycle's frames, stamped with the simulated time (nominal schedule).
    comps = decoded_frames(tmp_path / "bus.blf", "ASC_TorqueComp", relative=True)
    assert len(comps) == 500
    assert np.allclose(np.diff([t for t, _ in comps]), settings.period_s, atol=1e-6)
    # The limits bind (issue 12: 80 Nm and 80 Nm per cycle were never approached): this healthy
    # run uses at least 60 % of each and never exceeds them (to one DBC step of 0.05 Nm).
    torque = np.array([s["TorqueComp"] for _, s in comps])
    peak_nm, peak_step_nm = np.abs(torque).max(), np.abs(np.diff(torque)).max()
    max_abs, max_step = settings.envelope.max_abs_nm, settings.envelope.max_rate_nm_s * settings.period_s
    assert 0.6 * max_abs <= peak_nm <= max_abs + 0.025, (peak_nm, max_abs)
    assert 0.6 * max_step <= peak_step_nm <= max_step + 0.05 + 1e-9, (peak_step_nm, max_step)


def test_lost_wheel_frames_ramp_to_zero_and_control_resumes(settings, paper, tmp_path):
    """Rear wheel-speed frames stop from 3.7 s to 4.5 s (during the wet tip-in)."""
    log = tmp_path / "fault.blf"
    run = run_over_bus(paper, settings, "alqt", {"interface": "virtual", "channel": "t-fault"},
                       log_path=log, faults=[parse_fault("drop:ESC_WheelSpeedRear@3.7-4.5")])
    assert run.plant.unanswered == 0
    comps = decoded_frames(log, "ASC_TorqueComp", relative=True)
    t = np.array([ts for ts, _ in comps])
    torque = np.array([s["TorqueComp"] for _, s in comps])
    mode = np.array([s["Mode"] for _, s in comps])
    assert_envelope(torque, settings, t)          # never beyond the envelope, on any frame
    # Detected within the 3-cycle timeout (+1 cycle): safe modes from then on, torque ramps to 0.
    timeout_s = 3 * settings.period_s
    detected = t[np.flatnonzero(np.isin(mode, (AscMode.RAMP_OUT, AscMode.SAFE)))[0]]
    assert 3.7 < detected <= 3.7 + timeout_s + 2 * settings.period_s + 1e-9
    in_fault = (t >= detected) & (t < 4.5)
    assert set(mode[in_fault]) <= {AscMode.RAMP_OUT, AscMode.SAFE}
    assert np.all(np.abs(torque[in_fault][1:]) <= np.abs(torque[in_fault][:-1]) + 1e-9)  # ramps toward 0
    assert torque[(t > detected + 1.0) & (t < 4.5)].max(initial=0.0) == 0.0
    # The status frame says why.
    statuses = decoded_frames(log, "ASC_Status", relative=True)
    flags = [int(s["FaultFlags"]) for ts, s in statuses if detected <= ts < 4.5]
    assert flags and all(f & FaultFlag.ESC_WHEEL_SPEED_REAR_TIMEOUT for f in flags)
    assert not any(int(s["FaultFlags"]) & FaultFlag.ESC_WHEEL_SPEED_REAR_TIMEOUT
                   for ts, s in statuses if ts >= 4.5 + 0.2)
    # Frames back: control resumes after the recovery time (ACTIVE again, torque applied).
    resumed = (t >= 4.5 + 0.2) & (t < 5.8)
    assert np.all(mode[resumed] == AscMode.ACTIVE)
    assert np.abs(torque[(t >= 6.98) & (t < 8.0)]).max() > 5.0  # the cobble tip-in is compensated again


def test_without_the_front_trigger_the_deadline_runs_the_safe_ramp(settings, paper, tmp_path):
    """Realtime (wall clock): when the trigger frame stops, the ECU's own deadline still runs
    every cycle; the compensation ramps to 0 and the plant falls back to the demand torque."""
    short = paper.__class__(**{**paper.__dict__, "duration_s": 1.6})
    log = tmp_path / "rt.blf"
    run = run_over_bus(short, settings, "alqt", {"interface": "virtual", "channel": "t-deadline"},
                       pacing="realtime", log_path=log,
                       faults=[parse_fault("drop:ESC_WheelSpeedFront@0.6-1.2")])
    assert run.ecu.timer_cycles >= 20          # ~30 deadline cycles without trigger
    comps = decoded_frames(log, "ASC_TorqueComp", relative=True)
    torque = np.array([s["TorqueComp"] for _, s in comps])
    modes = [s["Mode"] for _, s in comps]
    assert_envelope(torque, settings)
    assert AscMode.SAFE in modes and modes[-1] == AscMode.ACTIVE
    # The ECU's frames stay valid (SAFE, Active 0): the engine applies the demand alone.
    tr = run.trace
    window = (tr.t_s > 0.6 + 0.3) & (tr.t_s < 1.2)
    assert np.array_equal(tr.engine_torque_nm[window], tr.demand_torque_nm[window])
    assert run.plant.fallback_cycles == 0 and math.isfinite(tr.accel_m_s2[-1])
