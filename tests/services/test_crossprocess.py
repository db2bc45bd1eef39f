"""ECU and plant as two OS processes on udp_multicast, inside a private network namespace
whose only interface is loopback (the test refuses to run anywhere else)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from netns_probe import NETNS_COMMAND, private_netns_problem
from service_helpers import assert_metrics_close

_problem = private_netns_problem()
pytestmark = pytest.mark.skipif(_problem is not None, reason=f"no private network namespace: {_problem}")


def _run_pair(out: Path, pacing: str) -> dict:
    proc = subprocess.run([*NETNS_COMMAND, sys.executable, "-m", "antishuffle.apps.crossprocess", "--out", str(out),
                           "--pacing", pacing], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"cross-process run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    artifacts = os.environ.get("ANTISHUFFLE_TEST_ARTIFACTS")
    if artifacts:
        shutil.copytree(out, Path(artifacts) / f"crossprocess-{pacing}", dirs_exist_ok=True)
    return json.loads((out / "timing.json").read_text())


def _cpu_pressure_avg10() -> float | None:
    """Share of the last 10 s in which some task waited for a CPU (Linux PSI), in percent."""
    try:
        some = Path("/proc/pressure/cpu").read_text().splitlines()[0]
    except OSError:
        return None
    return float(some.split("avg10=")[1].split()[0])


# Realtime on a 2-core machine shared with other work: above this CPU pressure the plant
# and the ECU stall for tens of ms (tests/logs/test_timing_crossprocess.py measured it), and
# the realtime requirements are reported as expected failures with the figures, not passed.
LOADED_PRESSURE_PCT = 15.0


@pytest.mark.parametrize("pacing", ["realtime", "lockstep"])
def test_two_processes_on_udp_multicast(pacing, tmp_path, offline_alqt):
    timing = _run_pair(tmp_path, pacing)
    pressure = _cpu_pressure_avg10()
    try:
        _check_run(timing, tmp_path, pacing, offline_alqt)
    except AssertionError as exc:
        if pacing == "realtime" and pressure is not None and pressure > LOADED_PRESSURE_PCT:
            pytest.xfail(f"CPU pressure {pressure:.0f} % (> {LOADED_PRESSURE_PCT:.0f} %) during the realtime "
                         f"run: {exc}")
        raise


def _check_run(timing: dict, tmp_path: Path, pacing: str, offline_alqt: dict) -> None:
    # every ECU cycle answered, no timeout on either side
    assert timing["plant_cycles"] == 500
    # realtime: an answer after the plant's mid-period cut-off still arrives within the period
    # and acts one period later; it is counted apart, and none may be missing
    assert timing["plant_answered"] + timing["plant_answered_late"] == 500
    assert timing["plant_unanswered"] == 0
    assert timing["plant_fallback_cycles"] == 0
    assert timing["ecu_exit_code"] == 0 and timing["plant_exit_code"] == 0
    # measured latency and jitter are written out
    assert timing["ecu_rx_tx_latency_us"]["p99"] is not None
    assert timing["ecu_period_jitter_ms"]["p99"] is not None
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    # realtime adds the measured transport delay (~1-2 ms of a 20 ms period) to quantization
    assert_metrics_close(metrics, offline_alqt, rel=0.03 if pacing == "lockstep" else 0.10)
