"""The bench's soak section: cycles and control steps beyond 2 ms in a 10-minute SCHED_FIFO soak.

    python -m antishuffle.apps.bench.soak_outliers [--quick] [--json FILE]

Runs ``antishuffle.apps.bench.soak`` (ECU and plant as two processes on udp_multicast in a
private network namespace, both under SCHED_FIFO, with its machine-stall probe) for
``SOAK_S`` seconds and keeps what the issue's outlier target needs: the cycles and control
steps beyond the soak's limit, the slowest of them with their cause (the ECU's own CPU time,
or the machine: the probe stalled at the same moment), the machine's stalls and other jobs'
real-time tasks seen meanwhile, when and by which command it was measured.

The target counts only for a soak of ``SOAK_S`` or longer; a shorter one (``--quick``
skips it: CI runs its own 2-minute soak) reports its counts and leaves the target
unmeasured.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from antishuffle.apps.bench.common import standalone_main
from antishuffle.netns import NETNS_COMMAND, private_netns_problem

SOAK_S = 600.0            # the target's "10-minute soak"
REALTIME_PRIORITY = 50    # the ECU's and the plant's; the soak's probe runs below both
SLOWEST_KEPT = 5


def _empty(reason: str, duration_s: float | None = None) -> dict:
    return {"skipped": reason, "duration_s": duration_s, "target_duration_s": SOAK_S, "cycles_over_limit": None,
            "steps_over_limit": None, "cycles_over_limit_in_target_soak": None, "steps_over_limit_in_target_soak": None}


def summary(soak: dict) -> dict:
    """The soak's report (soak.json) as the bench keeps it."""
    outliers = soak.get("outliers") or {}
    long_enough = soak["duration_s"] >= SOAK_S
    cycles_over, steps_over = outliers.get("cycles_over"), outliers.get("steps_over")
    return {
        "measured_at": soak.get("measured_at"), "command": soak.get("command"),
        "duration_s": soak["duration_s"], "target_duration_s": SOAK_S, "cycles": soak["cycles"],
        "realtime_priority": soak["realtime_priority"], "limit_ms": outliers.get("limit_ms"),
        "cycles_over_limit": cycles_over, "steps_over_limit": steps_over,
        # what the target reads: only a soak as long as the target's counts
        "cycles_over_limit_in_target_soak": cycles_over if long_enough else None,
        "steps_over_limit_in_target_soak": steps_over if long_enough else None,
        "cycle_max_us": outliers.get("cycle_max_us"), "step_max_us": outliers.get("step_max_us"),
        "own_work_over_limit": outliers.get("own_work_over_limit"),
        "slowest_over_limit": (outliers.get("slowest_over_limit") or [])[:SLOWEST_KEPT],
        "machine_stalls": outliers.get("probe_stalls"), "probe_periods": outliers.get("probe_periods"),
        "foreign_real_time": outliers.get("foreign_real_time"),
        "rx_tx_latency_us": soak.get("rx_tx_latency_us"), "period_jitter_ms": soak.get("period_jitter_ms"),
        "answers_late": soak["answers"]["late"], "answers_missed_period": soak["answers"]["missed_period"],
        "excused": soak.get("excused"),
        "kernels_compiled_in_loop": soak.get("kernels_compiled_in_loop"), "ecu_loop": soak.get("ecu_loop"),
        "rss_growth_mb": soak.get("rss_growth_mb"), "cpu_pressure": soak.get("cpu_pressure"),
        "load_average_end": soak.get("load_average_end"), "problems": soak.get("problems"),
    }


def run(quick: bool = False, duration_s: float = SOAK_S) -> dict:
    if quick:
        return _empty("not run with --quick (CI runs its own 2-minute soak; the target needs "
                      f"{SOAK_S:.0f} s)")
    problem = private_netns_problem()
    if problem is not None:
        return _empty(problem)
    with tempfile.TemporaryDirectory(prefix="antishuffle-bench-soak-") as tmp:
        cmd = [*NETNS_COMMAND, sys.executable, "-m", "antishuffle.apps.bench.soak", "--duration", f"{duration_s:g}",
               "--realtime-priority", str(REALTIME_PRIORITY), "--out", tmp]
        print(f"soak: {duration_s:.0f} s under SCHED_FIFO (progress every 10 s) ...", file=sys.stderr, flush=True)
        # the soak exits 1 on a lost frame or a missed deadline: the bench reports it, never fails on it
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, timeout=duration_s + 300)
        path = Path(tmp) / "soak.json"
        if not path.exists():
            return _empty(f"the soak wrote no soak.json (exit {proc.returncode}): {proc.stdout.strip()[-600:]}",
                          duration_s)
        return summary(json.loads(path.read_text()))


def report(r: dict) -> list[str]:
    lines = ["Soak, SCHED_FIFO: cycles and control steps beyond 2 ms"]
    if r.get("skipped"):
        return lines + [f"  skipped: {r['skipped']}"]
    stalls = r.get("machine_stalls") or {}
    lines.append(f"  {r['duration_s']:.0f} s, {r['cycles']} cycles ({r['measured_at']}): {r['cycles_over_limit']} "
                 f"cycles and {r['steps_over_limit']} control steps beyond {r['limit_ms']:g} ms (max cycle "
                 f"{r['cycle_max_us']:.0f} us, max step {r['step_max_us']:.0f} us; {r['own_work_over_limit']} of the "
                 f"slow cycles with as much CPU time as wall time); the machine stalled {stalls.get('count')} times, "
                 f"up to {stalls.get('max_ms', 0):.1f} ms; problems: {r['problems'] or 'none'}")
    if r["duration_s"] < SOAK_S:
        lines.append(f"  shorter than the target's {SOAK_S:.0f} s: the target is not measured by this run")
    return lines


def main(argv: list[str] | None = None) -> int:
    return standalone_main(__doc__, run, report, argv)


if __name__ == "__main__":
    sys.exit(main())
