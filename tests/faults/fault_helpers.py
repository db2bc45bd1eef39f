"""Helpers of the fault tests: a fault run over the virtual bus, decoded from its log."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from antishuffle.apps.bus_loop import BusRun, run_over_bus
from antishuffle.bus import AscMode, FaultFlag
from antishuffle.faults import parse_fault
from antishuffle.telemetry.sink import RecordingSink
from antishuffle.timing import decoded_frames

SAFE_MODES = (AscMode.RAMP_OUT, AscMode.SAFE)


@dataclasses.dataclass
class FaultRun:
    run: BusRun
    t_s: np.ndarray            # ASC_TorqueComp frames, simulated time
    torque_nm: np.ndarray
    mode: np.ndarray
    status: list[tuple[float, int]]   # (t, FaultFlags) of ASC_Status frames
    telemetry: RecordingSink
    log: Path


def fault_run(scenario, settings, tmp_path: Path, faults: list[str], pacing: str = "lockstep",
              channel: str = "faults") -> FaultRun:
    sink = RecordingSink()
    log = tmp_path / "bus.blf"
    run = run_over_bus(scenario, settings, "alqt", {"interface": "virtual", "channel": f"{channel}-{tmp_path.name}"},
                       pacing=pacing, log_path=log, faults=[parse_fault(f) for f in faults],
                       ecu_telemetry=sink, answer_timeout_s=0.2)
    comps = decoded_frames(log, "ASC_TorqueComp")
    return FaultRun(run=run, t_s=np.array([t for t, _ in comps]), torque_nm=np.array([s["TorqueComp"] for _, s in comps]),
                    mode=np.array([s["Mode"] for _, s in comps]),
                    status=[(t, int(s["FaultFlags"])) for t, s in decoded_frames(log, "ASC_Status")],
                    telemetry=sink, log=log)


def assert_envelope(fr: FaultRun, settings) -> None:
    """Every compensation frame on the bus inside the absolute and rate limits."""
    step = settings.envelope.max_rate_nm_s * settings.period_s + 0.05 + 1e-9   # + one DBC LSB
    assert np.all(np.abs(fr.torque_nm) <= settings.envelope.max_abs_nm + 1e-9), fr.torque_nm.max()
    jumps = np.abs(np.diff(fr.torque_nm))
    assert np.all(jumps <= step), f"rate limit broken at t = {fr.t_s[1:][jumps > step]}"


__all__ = ["SAFE_MODES", "FaultFlag", "assert_envelope", "fault_run"]
