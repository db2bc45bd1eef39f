"""ECU and plant as two OS processes on udp_multicast, inside a private network namespace
whose only interface is loopback (the test refuses to run anywhere else).

Everything here is functional and asserted on any machine, in both pacings: exit codes,
cycle counts, every trigger answered (the ECU's own log), every answer taken by the plant
and none on the demand torque alone, no frame lost or corrupted, undamaged time stamps in
both logs, the envelope on every ASC_TorqueComp on the bus, and the metrics against the
offline run. Realtime runs both processes under SCHED_FIFO where the user may (root), as
each would run on its own ECU: what another job on the same cores does to the timing is
then not what is tested here; tests/logs/test_timing_crossprocess.py checks the timing.
One figure here is timing all the same: a realtime period whose answer did not come within
it (a hypervisor stall of the ECU's vCPU does that under any priority). Under SCHED_FIFO it
is checked as a timing figure: a probe per CPU runs beside the pair, and a missed answer
passes, visibly, only at a machine stall they measured in that period.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from antishuffle.apps.bench.stall_probe import explained
from envelope_check import assert_envelope_on_log
from netns_probe import NETNS_COMMAND, private_netns_problem
from service_helpers import assert_metrics_close
from timing_verdicts import Baseline, check_timing

_problem = private_netns_problem()
pytestmark = pytest.mark.skipif(_problem is not None, reason=f"no private network namespace: {_problem}")

CYCLES = 500                 # the paper scenario: 10 s of 20 ms periods
ECU_PRIORITY, PLANT_PRIORITY = 50, 49
PROBE_PRIORITY = 48          # the stall probes: below both, they measure the machine
REALTIME_REL = 0.10          # metrics vs offline: the transport delay acts inside the period
LOCKSTEP_REL = 0.03          # quantization only


def may_use_sched_fifo() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("chrt") is not None


def _run_pair(out: Path, pacing: str) -> dict:
    command = [*NETNS_COMMAND, sys.executable, "-m", "antishuffle.apps.crossprocess", "--out", str(out),
               "--pacing", pacing]
    if pacing == "realtime" and may_use_sched_fifo():
        command += ["--realtime-priority", str(ECU_PRIORITY), "--plant-realtime-priority", str(PLANT_PRIORITY),
                    "--stall-probe-priority", str(PROBE_PRIORITY)]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"cross-process run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    artifacts = os.environ.get("ANTISHUFFLE_TEST_ARTIFACTS")
    if artifacts:
        shutil.copytree(out, Path(artifacts) / f"crossprocess-{pacing}", dirs_exist_ok=True)
    return json.loads((out / "timing.json").read_text())


@pytest.mark.parametrize("pacing", ["realtime", "lockstep"])
def test_two_processes_on_udp_multicast(pacing, tmp_path, offline_alqt, settings):
    timing = _run_pair(tmp_path, pacing)
    assert timing["ecu_exit_code"] == 0 and timing["plant_exit_code"] == 0
    # every period answered and taken: in realtime an answer after the plant's mid-period
    # cut-off still arrives within the period and acts one period later, counted apart
    assert timing["plant_cycles"] == CYCLES
    missed = timing["plant_unanswered"]
    assert timing["plant_answered"] + timing["plant_answered_late"] + missed == CYCLES
    if timing["plant_unanswered_attributed"] is None:   # lockstep, or realtime without SCHED_FIFO
        assert missed == 0 and timing["plant_fallback_cycles"] == 0
    else:
        _check_missed_answers_at_machine_stalls(timing)
        assert timing["plant_fallback_cycles"] <= missed   # the demand alone only where an answer missed
    plant, ecu = timing["logs"]["plant"], timing["logs"]["ecu"]
    for side, log in (("plant", plant), ("ecu", ecu)):
        assert "error" not in log, f"{side}.blf unreadable: {log}"
        # time stamps from one clock: never back, no repeated stamp, no answer before its trigger
        assert log["damage"] == [], f"{side}.blf: {[d['text'] for d in log['damage']]}"
        for name, m in log["messages"].items():
            assert m["known"], f"{side}.blf has frames of {m['id']}, not in the DBC"
            assert (m["counter_jumps"], m["crc_errors"], m["dlc_errors"]) == (0, 0, 0), f"{side}.blf {name}: {m}"
    # every trigger ran an ECU cycle, which sends its answer (and the plant took them all, above)
    assert timing["ecu_cycles"] - timing["ecu_timer_cycles"] == CYCLES, timing
    assert ecu["latency"]["negative"] == 0 and plant["latency"]["negative"] == 0
    # the measured figures are written out
    assert timing["ecu_rx_tx_latency_us"]["p99"] is not None and timing["ecu_period_jitter_ms"]["p99"] is not None
    assert assert_envelope_on_log(tmp_path / "plant.blf", settings) >= CYCLES
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert_metrics_close(metrics, offline_alqt, rel=LOCKSTEP_REL if pacing == "lockstep" else REALTIME_REL)


def _check_missed_answers_at_machine_stalls(timing: dict) -> None:
    count, _, named = explained(timing["plant_unanswered_attributed"])
    check_timing("realtime plant periods without the answer in time, SCHED_FIFO", timing["plant_unanswered"],
                 unit="", requirement=0, derived=count,
                 baseline=Baseline(f"of them within a machine stall the per-CPU probes saw ({named or 'none'}), "
                                   "same run", count, ""))
