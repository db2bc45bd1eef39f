"""Helpers of the fault tests: a fault run over the virtual bus, decoded from its log."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import can
import numpy as np

from antishuffle.apps.bus_loop import BusRun, run_over_bus
from antishuffle.bus import AscMode, FaultFlag, MessageCodec, load_database
from antishuffle.faults import parse_fault
from antishuffle.telemetry.sink import RecordingSink
from antishuffle.timing import decoded_frames

SAFE_MODES = (AscMode.RAMP_OUT, AscMode.SAFE)
START_TIME_S = 1_767_225_600.0   # 2026-01-01T00:00:00Z: the lockstep log's date; times below are since then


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
                       ecu_telemetry=sink, answer_timeout_s=0.2, start_time_s=START_TIME_S)
    comps = decoded_frames(log, "ASC_TorqueComp", relative=True)
    return FaultRun(run=run, t_s=np.array([t for t, _ in comps]), torque_nm=np.array([s["TorqueComp"] for _, s in comps]),
                    mode=np.array([s["Mode"] for _, s in comps]),
                    status=[(t, int(s["FaultFlags"])) for t, s in decoded_frames(log, "ASC_Status", relative=True)],
                    telemetry=sink, log=log)


def counter_steps(log: Path, name: str) -> list[tuple[float, int]]:
    """(t, alive-counter step) of each frame of ``name`` after the first, in the log: 1 for
    a frame that follows its predecessor, 2 after one lost frame, 3 after two ..."""
    codec = MessageCodec(load_database())
    frame_id = codec.frame_id(name)
    modulus = codec.e2e_config(name).counter_modulus
    counters = []
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            if msg.arbitration_id == frame_id:
                result = codec.decode(frame_id, bytes(msg.data), dlc=msg.dlc)
                if result.ok:
                    counters.append((round(msg.timestamp - START_TIME_S, 6), result.counter))
    return [(t, (c - c0) % modulus) for (_, c0), (t, c) in zip(counters, counters[1:])]


def assert_nothing_flagged(fr: FaultRun, *, before_s: float | None = None, after_s: float | None = None) -> None:
    """No fault flag in the status frames and no fault in the telemetry: over the whole run,
    or (given ``before_s`` / ``after_s``) in the stretches before ``before_s`` and from
    ``after_s`` on."""
    def quiet(t: float) -> bool:
        if before_s is None and after_s is None:
            return True
        return (before_s is not None and t < before_s) or (after_s is not None and t >= after_s)

    flagged = [(round(t, 3), FaultFlag(flags)) for t, flags in fr.status if quiet(t) and flags]
    assert not flagged, f"fault flags where there is no fault: {flagged[:5]}"
    named = [(round(s["t_s"], 3), s["faults"]) for s in fr.telemetry.telemetry if quiet(s["t_s"]) and s["faults"]]
    assert not named, f"faults in the telemetry where there is no fault: {named[:5]}"


def assert_envelope(fr: FaultRun, settings) -> None:
    """Every compensation frame on the bus inside the configured absolute and rate limits,
    and every frame of the safe state within its ramp-out."""
    from envelope_check import assert_envelope as check

    check(fr.torque_nm, settings, fr.t_s, modes=fr.mode)


__all__ = ["SAFE_MODES", "FaultFlag", "assert_envelope", "assert_nothing_flagged", "counter_steps", "fault_run"]
