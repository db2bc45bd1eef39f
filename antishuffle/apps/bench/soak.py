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
"""

from __future__ import annotations

import argparse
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
from antishuffle.memory import rss_kib
from antishuffle.resources import config_file
from plant_sim.scenario import load_scenario

SETTLE_S = 10.0   # the "start" memory is read after this much running (imports, JIT, caches)


def rss_mb(pid: int) -> float | None:
    kib = rss_kib(pid)
    return None if kib is None else kib / 1024.0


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
        rss_start, rss_end = None, {}
        while plant.poll() is None:
            time.sleep(1.0)
            elapsed = time.monotonic() - started
            if rss_start is None and elapsed >= SETTLE_S:
                rss_start = {"ecu": rss_mb(ecu.pid), "plant": rss_mb(plant.pid)}
            if int(elapsed) % 10 == 0:
                print(f"soak: {elapsed:5.0f} / {loops * scenario.duration_s:.0f} s, ECU RSS {rss_mb(ecu.pid):.1f} MB",
                      file=sys.stderr, flush=True)
            if rss_start is not None:  # the last reading while both still run is the "end"
                now = {"ecu": rss_mb(ecu.pid), "plant": rss_mb(plant.pid)}
                rss_end = {k: v if v is not None else rss_end.get(k) for k, v in now.items()}
        plant_code = plant.wait()
        pressure.stop()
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
    sys.exit(main())
