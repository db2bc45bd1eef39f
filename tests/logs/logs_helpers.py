"""Helpers of the log, replay and timing tests: paths, frame builders, subprocess runs."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path

import can

from antishuffle.bus import MessageCodec, load_database

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
DATA = REPO / "tests" / "data"
GOLDEN_LOG = DATA / "golden-alqt.blf"
GOLDEN_SCENARIO = DATA / "golden-scenario.toml"
PYTHON = sys.executable

# python-can writers that have a reader (the .txt Printer has none; .mf4 needs asammdf)
READABLE_FORMATS = (".blf", ".asc", ".log", ".trc", ".csv", ".db")


def child_env() -> dict[str, str]:
    """Environment of a child Python: the checkout importable, one BLAS thread."""
    env = dict(os.environ, PYTHONPATH=str(REPO), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    return env


def write_log(path: Path, messages: Iterable[can.Message]) -> Path:
    """``messages`` written with python-can's writer for ``path``'s extension."""
    with can.Logger(str(path)) as writer:
        for msg in messages:
            writer.on_message_received(msg)
        if isinstance(writer, can.SqliteWriter):
            # python-can's SqliteWriter drops what is still queued beyond one batch at stop()
            deadline = time.monotonic() + 10.0
            while not writer.buffer.empty() and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(2 * writer.GET_MESSAGE_TIMEOUT)
    return path


def periodic_frames(*, cycles: int = 50, period_s: float = 0.02, t0: float = 1000.0,
                    jitter_s: dict[int, float] | None = None, drop: set[tuple[str, int]] | None = None,
                    response_delay_s: float = 0.001) -> list[can.Message]:
    """A clean log of the project's bus: per cycle ESC_WheelSpeedRear, EMS_EngineData,
    ESC_WheelSpeedFront at ``t0 + k * period``, then ASC_TorqueComp ``response_delay_s``
    later, and ASC_Status every fifth cycle; E2E-correct (counters and CRC by the codec).

    ``jitter_s`` shifts cycle k's frames by that much; ``drop`` leaves out (message, k).
    """
    codec = MessageCodec(load_database())
    values = {
        "EMS_EngineData": {"EngineSpeed": 2000.0, "DriverDemandTorque": 50.0, "ActualTorque": 50.0},
        "ESC_WheelSpeedRear": {"WheelSpeedRL": 16.0, "WheelSpeedRR": 16.0},
        "ESC_WheelSpeedFront": {"WheelSpeedFL": 16.5, "WheelSpeedFR": 16.5},
        "ASC_TorqueComp": {"Mode": 1, "Active": 1, "TorqueComp": 1.5},
        "ASC_Status": {"RoadClass": 1, "SlopeEstimate": 20.0, "FaultFlags": 0, "OverrunCount": 0},
    }
    jitter_s = jitter_s or {}
    drop = drop or set()
    out = []
    for k in range(cycles):
        t = t0 + k * period_s + jitter_s.get(k, 0.0)
        plan = [("ESC_WheelSpeedRear", t), ("EMS_EngineData", t + 0.0001), ("ESC_WheelSpeedFront", t + 0.0002),
                ("ASC_TorqueComp", t + 0.0002 + response_delay_s)]
        if k % 5 == 4:
            plan.append(("ASC_Status", t + 0.0003 + response_delay_s))
        for name, stamp in plan:
            frame = codec.encode(name, values[name])  # the counter advances even for a dropped frame
            if (name, k) in drop:
                continue
            msg = frame.to_can_message()
            msg.timestamp = stamp
            msg.channel = 0
            out.append(msg)
    return out


def odd_frames(t0: float) -> list[can.Message]:
    """Frames other tools write: an id not in the DBC (standard and extended), an error
    frame, a remote frame, a CAN FD frame."""
    return [
        can.Message(timestamp=t0 + 0.001, arbitration_id=0x7A1, data=b"\x01\x02", is_extended_id=False, channel=0),
        can.Message(timestamp=t0 + 0.002, arbitration_id=0x18FEF100, data=bytes(8), is_extended_id=True, channel=0),
        can.Message(timestamp=t0 + 0.003, is_error_frame=True, arbitration_id=0x20000080, dlc=8,
                    data=bytes(8), channel=0),
        can.Message(timestamp=t0 + 0.004, arbitration_id=0x123, is_remote_frame=True, dlc=4,
                    is_extended_id=False, channel=0),
        can.Message(timestamp=t0 + 0.005, arbitration_id=0x456, is_fd=True, bitrate_switch=True,
                    data=bytes(range(12)), is_extended_id=False, channel=0),
    ]


def run_cli(args: list[str], timeout: float = 120.0, **kwargs) -> subprocess.CompletedProcess:
    """``antishuffle ARGS`` in a child process."""
    return subprocess.run([PYTHON, "-m", "antishuffle.apps.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=child_env(), **kwargs)
