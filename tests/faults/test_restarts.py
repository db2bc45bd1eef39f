"""ECU killed and restarted mid-run; plant restarted mid-run (two OS processes on
udp_multicast in a private network namespace; skipped where none can be made)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from antishuffle.bus import AscMode, FaultFlag
from antishuffle.timing import decoded_frames
from envelope_check import assert_envelope

from netns_probe import NETNS_COMMAND, private_netns_problem

HERE = Path(__file__).resolve().parent

_problem = private_netns_problem()
pytestmark = pytest.mark.skipif(_problem is not None, reason=f"no private network namespace: {_problem}")


def _drive(which: str, out: Path) -> dict:
    proc = subprocess.run([*NETNS_COMMAND, sys.executable, str(HERE / "restart_driver.py"), which, str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_ecu_killed_and_restarted(tmp_path):
    summary = _drive("ecu", tmp_path)
    assert summary["plant_rc"] == 0 and summary["ecu2_rc"] == 0
    stats = json.loads((tmp_path / "plant-1.json").read_text())
    # while no ECU runs, the engine applies the demand alone, and counts it
    assert stats["fallback_cycles"] >= 10
    assert stats["cycles"] == 500
    comps = decoded_frames(tmp_path / "plant-1.blf", "ASC_TorqueComp")
    t = np.array([ts for ts, _ in comps])
    mode = np.array([s["Mode"] for _, s in comps])
    gap = np.diff(t).max()
    assert gap > 0.2, "the ECU's frames should stop while it is down"
    resumed = t[np.argmax(np.diff(t)) + 1]
    after = mode[t > resumed + 0.5]
    assert after.size > 50 and np.all(after == AscMode.ACTIVE), "the restarted ECU controls again"


def test_plant_restarted(tmp_path, settings):
    summary = _drive("plant", tmp_path)
    assert summary["plant2_rc"] == 0 and summary["ecu_rc"] == 0
    comps = decoded_frames(tmp_path / "ecu-1.blf", "ASC_TorqueComp")
    statuses = decoded_frames(tmp_path / "ecu-1.blf", "ASC_Status")
    mode = np.array([s["Mode"] for _, s in comps])
    torque = np.array([s["TorqueComp"] for _, s in comps])
    # the plant's death: inputs time out -> safe state, flagged in the status frame
    safe = np.isin(mode, (AscMode.RAMP_OUT, AscMode.SAFE))
    assert safe.any()
    assert any(int(s["FaultFlags"]) & FaultFlag.ESC_WHEEL_SPEED_FRONT_TIMEOUT for _, s in statuses)
    assert_envelope(torque, settings)
    # ACTIVE with the first plant, SAFE while none runs, ACTIVE again with the new plant
    # (its counters start from 0: accepted after the timeout)
    runs = [int(m) for i, m in enumerate(mode) if i == 0 or m != mode[i - 1]]
    runs = [m for m in runs if m != AscMode.RAMP_OUT]
    pattern = [AscMode.ACTIVE, AscMode.SAFE, AscMode.ACTIVE]
    assert any(runs[i:i + 3] == pattern for i in range(len(runs))), f"mode sequence {runs}"
