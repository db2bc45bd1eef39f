"""ECU and plant as two OS processes on ``udp_multicast`` (run inside a private network
namespace: ``scripts/in-private-netns python -m antishuffle.apps.crossprocess ...``).

Starts the ECU, waits for its "ready" line (never a sleep: imports are slow on some
machines), runs the plant over the scenario, stops the ECU with SIGTERM, and writes into
OUT: metrics.json (plant), ecu-stats.json, plant-stats.json, ecu.blf, plant.blf, and
timing.json: RX->TX latency, period jitter, peak RSS of both processes, the timing report
of both logs (``antishuffle timing`` with the first 0.1 s of start-up left out), and the
machine with the load other jobs put on it during the run (load average, CPU pressure).
Exits non-zero if a process failed.

``--realtime-priority N`` runs the ECU with ``[task] realtime_priority = N`` (SCHED_FIFO) from
a copy of its service config written to OUT; ``--plant-realtime-priority N`` starts the
plant under ``chrt -f N`` (the plant has no such setting: in a car the ESC and engine
modules are real-time nodes of their own, and the ECU's frame-triggered period follows them).
``--stall-probe-priority N`` runs a machine-stall probe per CPU under SCHED_FIFO N
(``antishuffle.apps.bench.stall_probe``; below both services) and writes into timing.json
each plant period without its answer beside the machine stall that overlaps it, if any.
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from antishuffle.apps.bench.common import CpuPressure, load_average, machine
from antishuffle.apps.bench.stall_probe import (attribute_periods, finish_probes, kept_stalls, stall_needed_s,
                                                start_probes)
from antishuffle.bus import load_database, require_loopback_only_namespace
from antishuffle.bus.contract import control_period_s
from antishuffle.command import run_cli
from antishuffle.timing import LogReadError, analyze, load_log
from antishuffle.memory import rss_kib
from antishuffle.resources import config_file
from ecu.service_config import load_ecu_service_config
from plant_sim.sensors import seed_argument


def _wait_ready(proc: subprocess.Popen, timeout_s: float) -> list[str]:
    """Echo the ECU's lines until it reports ready; returns them."""
    deadline = time.monotonic() + timeout_s
    lines = []
    for line in proc.stdout:
        sys.stdout.write(f"[ecu] {line}")
        lines.append(line.rstrip("\n"))
        if "ready" in line:
            return lines
        if time.monotonic() > deadline:
            break
    raise RuntimeError(f"the ECU did not report ready within {timeout_s} s (exit code {proc.poll()})")


def realtime_service_config(source: Path, priority: int, out_dir: Path) -> Path:
    """A copy of the service config ``source`` with ``[task] realtime_priority = priority``,
    written to ``out_dir``; relative paths in it that exist next to ``source`` become absolute."""
    def absolute(match: re.Match) -> str:
        value = match.group(2)
        candidate = source.parent / value
        return f'{match.group(1)}"{candidate.resolve()}"' if not Path(value).is_absolute() and candidate.exists() \
            else match.group(0)

    text = re.sub(r'^(\s*\w+\s*=\s*)"([^"]+)"', absolute, source.read_text(), flags=re.MULTILINE)
    text, n = re.subn(r"^(\s*realtime_priority\s*=\s*)\d+", rf"\g<1>{priority}", text, flags=re.MULTILINE)
    if n == 0:
        text, n = re.subn(r"^\[task\]\s*$", f"[task]\nrealtime_priority = {priority}", text, count=1,
                          flags=re.MULTILINE)
    if n == 0:
        raise ValueError(f"{source}: no [task] section to set realtime_priority in")
    target = out_dir / f"{source.stem}-rt{priority}.toml"
    target.write_text(text)
    load_ecu_service_config(target)   # validated before use, as the ECU will
    return target


STARTUP_S = 0.1   # the logs' start-up: the plant's socket holds the ECU's frames until its first cycle


def _log_timing(path: Path) -> dict | None:
    """``antishuffle timing`` of one process's log, the start-up left out."""
    try:
        return analyze(load_log(path), skip_s=STARTUP_S).to_json()
    except (OSError, LogReadError) as exc:
        return {"error": str(exc)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--pacing", choices=("realtime", "lockstep"), default="realtime")
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--controller", default="alqt")
    parser.add_argument("--seed", type=seed_argument, default=None)
    parser.add_argument("--ready-timeout", type=float, default=120.0)
    parser.add_argument("--run-timeout", type=float, default=600.0)
    parser.add_argument("--realtime-priority", type=int, default=0, metavar="N",
                        help="ECU under SCHED_FIFO priority N (a copy of its service config); 0 = as configured")
    parser.add_argument("--time-scale", type=float, default=None, metavar="K",
                        help="realtime K times slower than real time, both processes (an emulated machine)")
    parser.add_argument("--plant-realtime-priority", type=int, default=0, metavar="N",
                        help="plant under SCHED_FIFO priority N (chrt -f N); 0 = normal scheduling")
    parser.add_argument("--stall-probe-priority", type=int, default=0, metavar="N",
                        help="run the machine-stall probes (one per CPU, SCHED_FIFO N, below the services) and "
                             "set each plant period without its answer beside the stalls they saw; 0 = none")
    parser.add_argument("--ecu-config", type=Path, default=None,
                        help="the ECU's service config (default: config/services/ecu-udp.toml)")
    parser.add_argument("--plant-config", type=Path, default=None,
                        help="the plant's service config (default: config/services/plant-udp.toml)")
    args = parser.parse_args(argv)
    require_loopback_only_namespace()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    ecu_config = args.ecu_config or config_file("services", "ecu-udp.toml")
    if args.realtime_priority > 0:
        ecu_config = realtime_service_config(ecu_config, args.realtime_priority, out)
    ecu_cmd = [py, "-m", "ecu", "--config", str(ecu_config),
               "--controller", args.controller, "--log", str(out / "ecu.blf"),
               "--stats-json", str(out / "ecu-stats.json"), "--no-telemetry"]
    if args.pacing == "lockstep":
        ecu_cmd += ["--time-base", "frames"]
    plant_cmd = [py, "-m", "antishuffle.apps.cli", "plant", "--config",
                 str(args.plant_config or config_file("services", "plant-udp.toml")),
                 "--pacing", args.pacing, "--scenario", args.scenario, "--label", args.controller,
                 "--json", str(out / "metrics.json"), "--stats-json", str(out / "plant-stats.json"),
                 "--log", str(out / "plant.blf"), "--no-telemetry"]
    if args.seed is not None:
        plant_cmd += ["--seed", str(args.seed)]
    if args.time_scale is not None:
        ecu_cmd += ["--time-scale", f"{args.time_scale:g}"]
        plant_cmd += ["--time-scale", f"{args.time_scale:g}"]
    if args.plant_realtime_priority > 0:
        chrt = shutil.which("chrt")
        if chrt is None:
            raise SystemExit("--plant-realtime-priority needs chrt (util-linux)")
        plant_cmd = [chrt, "-f", str(args.plant_realtime_priority), *plant_cmd]
    host = machine()
    pressure = CpuPressure()
    ecu = subprocess.Popen(ecu_cmd, stdout=subprocess.PIPE, text=True, bufsize=1)
    ecu_peak_rss_kb = plant_peak_rss_kb = None
    probes: list = []
    probed = None
    ecu_lines: list[str] = []
    try:
        ecu_lines = _wait_ready(ecu, args.ready_timeout)
        pressure.start()
        plant = subprocess.Popen(plant_cmd)
        if args.stall_probe_priority > 0:
            probes = start_probes(out, {"ecu": ecu.pid, "plant": plant.pid}, args.run_timeout,
                                  args.stall_probe_priority)
        try:
            plant.wait(timeout=args.run_timeout)
        except subprocess.TimeoutExpired:
            plant.kill()
            plant.wait()
            raise
        pressure.stop()
        plant_peak_rss_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # the only child waited for
        probed = finish_probes(probes) if probes else None
    finally:
        ecu_peak_rss_kb = rss_kib(ecu.pid, peak=True)
        ecu.send_signal(signal.SIGTERM)
        try:
            rest, _ = ecu.communicate(timeout=30)
            sys.stdout.write("".join(f"[ecu] {line}\n" for line in rest.splitlines()))
        except subprocess.TimeoutExpired:
            ecu.kill()
            ecu.communicate()
    ecu_stats = json.loads((out / "ecu-stats.json").read_text())
    plant_stats = json.loads((out / "plant-stats.json").read_text())
    period_s = control_period_s(load_database()) * (args.time_scale or 1.0)   # on the wall clock
    timing = {
        "pacing": args.pacing,
        "ecu_rx_tx_latency_us": ecu_stats["rx_tx_latency_us"],
        "ecu_period_ms": ecu_stats["period_ms"],
        "ecu_period_jitter_ms": ecu_stats["period_jitter_ms"],
        "ecu_compute_us": ecu_stats["compute_us"],
        "ecu_overruns": ecu_stats["overruns"],
        "ecu_cycles": ecu_stats["cycles"],
        "ecu_timer_cycles": ecu_stats["timer_cycles"],
        "plant_cycles": plant_stats["cycles"],
        "plant_answered": plant_stats["answered"],
        "plant_answered_late": plant_stats["answered_late"],
        "plant_unanswered": plant_stats["unanswered"],
        # with --stall-probe-priority: each unanswered period beside the machine stalls then
        "plant_unanswered_attributed": None if probed is None else attribute_periods(
            plant_stats["unanswered_at_monotonic_s"], period_s, probed["stalls"],
            stall_needed_s(period_s, plant_stats["answer_latency_us"])),
        "stall_probe": None if probed is None else {
            "priority": args.stall_probe_priority, "periods_by_cpu": probed["periods_by_cpu"],
            **kept_stalls(probed["stalls"])},
        "plant_fallback_cycles": plant_stats["fallback_cycles"],
        "plant_late_cycles": plant_stats["late_cycles"],
        "ecu_exit_code": ecu.returncode,
        "plant_exit_code": plant.returncode,
        "ecu_scheduling": next((line for line in ecu_lines if line.startswith("scheduling:")), None),
        "plant_realtime_priority": args.plant_realtime_priority,
        "ecu_peak_rss_kb": ecu_peak_rss_kb,
        "plant_peak_rss_kb": plant_peak_rss_kb,
        # where the ECU's cycle went (ecu/service.py STAGES), and how its loop ran
        "ecu_service_cycle": ecu_stats.get("service_cycle"),
        "ecu_loop": {key: ecu_stats.get(key) for key in ("triggers_polled", "prewarm_skips", "gc_runs",
                                                         "deadline_holds", "kernels_compiled_in_loop")},
        "ecu_kernels": next((line for line in ecu_lines if "kernels" in line), None),
        "machine": host,
        "load_average_end": load_average(),
        "cpu_pressure_during_plant_run": pressure.share,
        "logs": {side: _log_timing(out / f"{side}.blf") for side in ("plant", "ecu")},
    }
    (out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    print(json.dumps({k: v for k, v in timing.items() if k not in ("logs", "machine")}, indent=2))
    return 0 if ecu.returncode == 0 and plant.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(run_cli(main))
