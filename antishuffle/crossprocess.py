"""ECU and plant as two OS processes on ``udp_multicast`` (run inside a private network
namespace: ``scripts/in-private-netns python -m antishuffle.crossprocess ...``).

Starts the ECU, waits for its "ready" line (never a sleep: imports are slow on some
machines), runs the plant over the scenario, stops the ECU with SIGTERM, and writes into
OUT: metrics.json (plant), ecu-stats.json, plant-stats.json, ecu.blf, plant.blf, and
timing.json (RX->TX latency and period jitter).  Exits non-zero if a process failed.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from antishuffle.bus import require_loopback_only_namespace
from antishuffle.resources import config_file


def _wait_ready(proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    for line in proc.stdout:
        sys.stdout.write(f"[ecu] {line}")
        if "ready" in line:
            return
        if time.monotonic() > deadline:
            break
    raise RuntimeError(f"the ECU did not report ready within {timeout_s} s (exit code {proc.poll()})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--pacing", choices=("realtime", "lockstep"), default="realtime")
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--controller", default="alqt")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--ready-timeout", type=float, default=120.0)
    parser.add_argument("--run-timeout", type=float, default=600.0)
    args = parser.parse_args(argv)
    require_loopback_only_namespace()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    ecu_cmd = [py, "-m", "ecu", "--config", str(config_file("services", "ecu-udp.toml")),
               "--controller", args.controller, "--log", str(out / "ecu.blf"),
               "--stats-json", str(out / "ecu-stats.json"), "--no-telemetry"]
    if args.pacing == "lockstep":
        ecu_cmd += ["--time-base", "frames"]
    plant_cmd = [py, "-m", "plant_sim", "--config", str(config_file("services", "plant-udp.toml")),
                 "--pacing", args.pacing, "--scenario", args.scenario, "--label", args.controller,
                 "--json", str(out / "metrics.json"), "--stats-json", str(out / "plant-stats.json"),
                 "--log", str(out / "plant.blf"), "--no-telemetry"]
    if args.seed is not None:
        plant_cmd += ["--seed", str(args.seed)]
    ecu = subprocess.Popen(ecu_cmd, stdout=subprocess.PIPE, text=True, bufsize=1)
    try:
        _wait_ready(ecu, args.ready_timeout)
        plant = subprocess.run(plant_cmd, timeout=args.run_timeout)
    finally:
        ecu.send_signal(signal.SIGTERM)
        try:
            rest, _ = ecu.communicate(timeout=30)
            sys.stdout.write("".join(f"[ecu] {line}\n" for line in rest.splitlines()))
        except subprocess.TimeoutExpired:
            ecu.kill()
            ecu.communicate()
    ecu_stats = json.loads((out / "ecu-stats.json").read_text())
    plant_stats = json.loads((out / "plant-stats.json").read_text())
    timing = {
        "pacing": args.pacing,
        "ecu_rx_tx_latency_us": ecu_stats["rx_tx_latency_us"],
        "ecu_period_ms": ecu_stats["period_ms"],
        "ecu_period_jitter_ms": ecu_stats["period_jitter_ms"],
        "ecu_compute_us": ecu_stats["compute_us"],
        "ecu_overruns": ecu_stats["overruns"],
        "ecu_timer_cycles": ecu_stats["timer_cycles"],
        "plant_cycles": plant_stats["cycles"],
        "plant_answered": plant_stats["answered"],
        "plant_answered_late": plant_stats["answered_late"],
        "plant_unanswered": plant_stats["unanswered"],
        "plant_fallback_cycles": plant_stats["fallback_cycles"],
        "plant_late_cycles": plant_stats["late_cycles"],
        "ecu_exit_code": ecu.returncode,
        "plant_exit_code": plant.returncode,
    }
    (out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    print(json.dumps(timing, indent=2))
    return 0 if ecu.returncode == 0 and plant.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
