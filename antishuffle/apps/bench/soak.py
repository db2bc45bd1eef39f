"""Soak: ECU and plant as two processes, realtime, for a long time; the scenario loops.

    scripts/in-private-netns python -m antishuffle.apps.bench.soak --duration 600 [--out DIR]

Runs the loopable ``soak`` scenario (12 s, the car returns to its initial speed) over
udp_multicast in a private network namespace, as many loops as fit in ``--duration``,
and reports: deadline misses (ECU overruns, plant periods that overran), RX->TX latency
p50/p99/max, ECU period jitter, the resident memory of both processes near the start and at
the end, frames sent/received/lost in both directions, the faults counted, and the machine
with the load other jobs put on it (load average, CPU pressure during the run).
Exits 1 if memory grew by more than ``--max-rss-growth-mb``, a frame was lost, or a
deadline was missed.  A benchmark, not a unit test: CI runs it for 2 minutes.

Outliers: the ECU counts its cycles and control steps beyond 2 ms and keeps its slowest
cycles with their thread CPU time.  Meanwhile a probe (SCHED_FIFO, one priority below the
plant) wakes every 20 ms, polls the clock for 1 ms and notes every stretch it did not run
for more than 1 ms: the machine's own stalls (the hypervisor, other jobs' real-time tasks).
A slow cycle whose CPU time is far below its wall time, at a moment the probe stalled too,
waited for the machine; ``outliers`` says which is which.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from antishuffle.bus import require_loopback_only_namespace
from antishuffle.apps.bench.common import CpuPressure, load_average, machine
from antishuffle.apps.crossprocess import _wait_ready, realtime_service_config
from antishuffle.command import run_cli
from antishuffle.memory import rss_kib
from antishuffle.resources import config_file
from plant_sim.scenario import load_scenario

SETTLE_S = 10.0   # the "start" memory is read after this much running (imports, JIT, caches)
OUTLIER_MS = 2.0
PROBE_STALL_MS = 1.0
PROBE_SCRIPT = """
import json, sys, time
end, out = time.monotonic() + float(sys.argv[1]), sys.argv[2]
clock = time.monotonic_ns
stalls, periods, deadline = [], 0, clock() + 20_000_000
while clock() < end * 1e9:
    time.sleep(max(0.0, (deadline - clock()) / 1e9))
    last = clock()
    stop = last + 1_000_000
    while (now := clock()) < stop:
        if now - last > 1_000_000:
            stalls.append([last / 1e9, (now - last) / 1e6])
        last = now
    periods += 1
    deadline += 20_000_000
    if deadline < clock():
        stalls.append([deadline / 1e9, (clock() - deadline) / 1e6])   # woken this late
        deadline = clock() + 20_000_000
json.dump({"periods": periods, "stalls": stalls}, open(out, "w"))
"""


def _children(pid: int) -> list[int]:
    """The children of ``pid`` (chrt execs the plant, so there are none today; kept exact)."""
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def rss_mb(pid: int) -> float | None:
    kib = rss_kib(pid)
    return None if kib is None else kib / 1024.0


def foreign_real_time(own: set[int]) -> list[dict]:
    """Processes under SCHED_FIFO/RR right now that are not ``own`` and not kernel threads:
    other jobs' real-time tasks, which stop a SCHED_FIFO task of the same or lower priority."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        pid = int(stat.parent.name)
        fields = text[text.rindex(")") + 2:].split()
        policy, priority = int(fields[38]), int(fields[37])   # stat fields 41 and 40
        if policy in (1, 2) and pid not in own and cmdline:
            # the program's name only: a committed soak names no path of this machine
            program = Path(cmdline.split(b"\0")[0].decode(errors="replace")).name
            found.append({"pid": pid, "priority": priority, "command": program})
    return found


def _probe_chrt(ecu_priority: int) -> list[str]:
    """The probe runs one priority below the plant (which runs at the ECU's): it measures
    the machine, not the two services."""
    chrt = shutil.which("chrt")
    return [chrt, "-f", str(max(1, ecu_priority - 2))] if chrt and ecu_priority > 2 else []


def outlier_verdict(ecu_stats: dict, probe_path: Path) -> dict:
    """Cycles and steps beyond OUTLIER_MS, and for each of the slowest cycles beyond it
    whether the ECU worked that long (its CPU time) or waited for the machine (a probe stall
    at the same moment, or CPU time below the limit)."""
    counts = ecu_stats.get("outliers", {})
    cycle = ecu_stats["service_cycle"]
    try:
        probe = json.loads(probe_path.read_text())
    except (OSError, ValueError):
        probe = {"periods": 0, "stalls": []}
    stalls = probe["stalls"]
    slow = []
    for w in cycle.get("worst_cycles", []):
        if w["cycle_us"] <= OUTLIER_MS * 1e3:
            continue
        near = [s for s in stalls if s[0] - 0.05 <= w["t_s"] <= s[0] + s[1] / 1e3 + 0.05]
        own = w["cpu_us"] > OUTLIER_MS * 1e3
        slow.append({**w, "probe_stall_ms": max((s[1] for s in near), default=None),
                     "cause": "the ECU's own work" if own else "the machine (CPU time below the limit"
                     + (", the probe stalled too)" if near else ")")})
    own_work = [w for w in slow if w["cause"] == "the ECU's own work"]
    return {"limit_ms": OUTLIER_MS, "cycles_over": counts.get("cycles"), "steps_over": counts.get("steps"),
            "cycle_max_us": cycle["cycle_us"]["max"], "step_max_us": cycle["stages_us"]["step"]["max"],
            "slowest_over_limit": slow, "probe_periods": probe["periods"],
            "probe_stalls": {"count": len(stalls), "max_ms": max((s[1] for s in stalls), default=0.0)},
            "met": counts.get("cycles") == 0 and counts.get("steps") == 0,
            "own_work_over_limit": len(own_work)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="seconds (default 600)")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--max-rss-growth-mb", type=float, default=5.0)
    parser.add_argument("--realtime-priority", type=int, default=0,
                        help="run ECU and plant under SCHED_FIFO at this priority (0: normal scheduling)")
    args = parser.parse_args(argv)
    require_loopback_only_namespace()
    out = args.out or Path(tempfile.mkdtemp(prefix="soak-"))
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario("soak")
    loops = max(1, math.ceil(args.duration / scenario.duration_s))
    py = sys.executable
    ecu_config = config_file("services", "ecu-udp.toml")
    chrt: list[str] = []
    if args.realtime_priority > 0:
        ecu_config = realtime_service_config(ecu_config, args.realtime_priority, out)
        chrt = [shutil.which("chrt") or "chrt", "-f", str(args.realtime_priority)]
    host = machine()
    started_at = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    command = ("python -m antishuffle.apps.bench.soak --duration " + f"{args.duration:g}"
               + (f" --realtime-priority {args.realtime_priority}" if args.realtime_priority else ""))
    pressure = CpuPressure()
    ecu = subprocess.Popen([py, "-m", "ecu", "--config", str(ecu_config),
                            "--stats-json", str(out / "ecu-stats.json"), "--no-telemetry"],
                           stdout=subprocess.PIPE, text=True, bufsize=1)
    try:
        _wait_ready(ecu, 120.0)
        threading.Thread(target=lambda: [None for _ in ecu.stdout], daemon=True).start()  # keep the pipe drained
        plant = subprocess.Popen([*chrt, py, "-m", "plant_sim", "--config", str(config_file("services", "plant-udp.toml")),
                                  "--scenario", "soak", "--loops", str(loops), "--pacing", "realtime",
                                  "--stats-json", str(out / "plant-stats.json"), "--no-telemetry"],
                                 stdout=subprocess.DEVNULL)
        started = time.monotonic()
        pressure.start()
        probe = subprocess.Popen([*_probe_chrt(args.realtime_priority), py, "-c", PROBE_SCRIPT,
                                  str(loops * scenario.duration_s), str(out / "probe.json")])
        rss_start, rss_end = None, {}
        foreign_seconds, foreign_seen = 0, set()
        while plant.poll() is None:
            time.sleep(1.0)
            elapsed = time.monotonic() - started
            if rss_start is None and elapsed >= SETTLE_S:
                rss_start = {"ecu": rss_mb(ecu.pid), "plant": rss_mb(plant.pid)}
            if int(elapsed) % 10 == 0:
                print(f"soak: {elapsed:5.0f} / {loops * scenario.duration_s:.0f} s, ECU RSS {rss_mb(ecu.pid):.1f} MB",
                      file=sys.stderr, flush=True)
            others = foreign_real_time({ecu.pid, plant.pid, probe.pid, *_children(plant.pid)})
            if others:
                foreign_seconds += 1
                foreign_seen.update((o["command"], o["priority"]) for o in others)
            if rss_start is not None:  # the last reading while both still run is the "end"
                now = {"ecu": rss_mb(ecu.pid), "plant": rss_mb(plant.pid)}
                rss_end = {k: v if v is not None else rss_end.get(k) for k, v in now.items()}
        plant_code = plant.wait()
        pressure.stop()
        probe.wait(timeout=60)
    finally:
        ecu.send_signal(signal.SIGTERM)
        try:
            ecu.wait(timeout=30)
        except subprocess.TimeoutExpired:
            ecu.kill()
    ecu_stats = json.loads((out / "ecu-stats.json").read_text())
    plant_stats = json.loads((out / "plant-stats.json").read_text())
    cycles = plant_stats["cycles"]
    answered = plant_stats["answered"] + plant_stats["answered_late"]
    report = {
        "measured_at": started_at, "command": command,
        "duration_s": loops * scenario.duration_s, "loops": loops, "cycles": cycles,
        "realtime_priority": args.realtime_priority,
        "deadline_misses": {"ecu_overruns": ecu_stats["overruns"], "plant_overran_periods": plant_stats["late_cycles"]},
        "rx_tx_latency_us": ecu_stats["rx_tx_latency_us"],
        "period_jitter_ms": ecu_stats["period_jitter_ms"],
        "rss_mb": {"start": rss_start, "end": rss_end},
        "frames": {"plant_sent": plant_stats["frames_sent"], "ecu_received": ecu_stats["frames_received"],
                   "ecu_sent": ecu_stats["frames_sent"], "plant_received": plant_stats["frames_received"],
                   "inputs_lost": plant_stats["frames_sent"] - ecu_stats["frames_received"],
                   "answers_missing": cycles - answered, "answers_late": plant_stats["answered_late"]},
        "faults": {"ecu_safe_cycles": ecu_stats["safe_cycles"], "ecu_timer_cycles": ecu_stats["timer_cycles"],
                   "plant_fallback_cycles": plant_stats["fallback_cycles"],
                   "plant_rejected_frames": plant_stats["rejected_frames"]},
        "exit_codes": {"ecu": ecu.returncode, "plant": plant_code},
        "machine": host, "load_average_end": load_average(), "cpu_pressure": pressure.share,
    }
    report["outliers"] = outlier_verdict(ecu_stats, out / "probe.json")
    report["outliers"]["foreign_real_time"] = {
        "seconds_seen": foreign_seconds,
        "processes": sorted({f"{cmd} (priority {prio})" for cmd, prio in foreign_seen})}
    report["kernels_compiled_in_loop"] = ecu_stats.get("kernels_compiled_in_loop")
    report["ecu_loop"] = {k: ecu_stats.get(k) for k in ("gc_runs", "triggers_polled", "prewarm_skips")}
    growth = {k: (rss_end[k] - rss_start[k]) for k in ("ecu", "plant")
              if rss_start and rss_start.get(k) and rss_end.get(k)}
    report["rss_growth_mb"] = growth
    problems = []
    if any(g > args.max_rss_growth_mb for g in growth.values()):
        problems.append(f"memory grew by {growth} MB (bound {args.max_rss_growth_mb} MB)")
    if report["frames"]["inputs_lost"] or report["frames"]["answers_missing"]:
        problems.append("frames lost")
    if ecu_stats["overruns"] or plant_stats["late_cycles"]:
        problems.append("deadlines missed")
    if ecu.returncode != 0 or plant_code != 0:
        problems.append(f"exit codes {report['exit_codes']}")
    report["problems"] = problems
    (out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps({k: v for k, v in report.items() if k != "machine"}, indent=2))
    print("soak: " + ("PASS" if not problems else "FAIL: " + "; ".join(problems)))
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(run_cli(main))
