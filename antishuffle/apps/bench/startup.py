"""ECU start-up: from starting the process to its "ready" line, after the install-time warm-up.

    python -m antishuffle.apps.bench.startup [--quick] [--json FILE]

In a new, empty numba cache directory (NUMBA_CACHE_DIR), as on a fresh install:

    warmup_s      ``antishuffle warmup``: every kernel compiled into the cache (once per install)
    cold_s        the ECU's first start after it (the kernels load from the cache the first time)
    warm_s        the next starts (median)
    no_warmup_s   a start in another empty cache without the warm-up: the ECU runs the reference
                  backend and says so -- it never compiles (antishuffle/kernel_cache.py)

The ECU runs ``config/services/ecu-virtual.toml`` on the in-process virtual bus (the same
imports and start-up as on udp_multicast or SocketCAN, no network namespace needed) with
``--max-cycles 1``.  The operating system's file cache is warm for all of them (the files
were just read): what differs is numba's cache.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from antishuffle.apps.bench.common import load_average, standalone_main
from antishuffle.command import run_cli
from antishuffle.physics._kernels import BACKEND_ENV
from antishuffle.resources import config_file

READY_TIMEOUT_S = 300.0


def ecu_command() -> list[str]:
    return [sys.executable, "-m", "ecu", "--config", str(config_file("services", "ecu-virtual.toml")),
            "--time-base", "monotonic", "--max-cycles", "1", "--no-telemetry"]


def _env(cache: Path) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    env.pop(BACKEND_ENV, None)
    return env


def time_to_ready(cache: Path) -> dict:
    """Start the ECU with ``cache``; seconds until it printed "ready", and what it said of its kernels."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(ecu_command(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(cache))
    ready_s, kernels = None, None
    for line in proc.stdout:
        if "kernels" in line and kernels is None:
            kernels = line.strip().replace(str(cache), "$NUMBA_CACHE_DIR")   # no path of this machine
        if "ready" in line:
            ready_s = time.perf_counter() - t0
            break
        if time.perf_counter() - t0 > READY_TIMEOUT_S:
            break
    _, err = proc.communicate(timeout=READY_TIMEOUT_S)
    if ready_s is None or proc.returncode != 0:
        return {"error": f"exit {proc.returncode}: {err.strip()[-300:]}"}
    return {"ready_s": ready_s, "kernels": kernels}


def run(quick: bool = False) -> dict:
    rounds = 1 if quick else 3
    with tempfile.TemporaryDirectory(prefix="antishuffle-bench-startup-") as tmp:
        cache, cold_cache = Path(tmp) / "numba-cache", Path(tmp) / "no-warmup"
        t0 = time.perf_counter()
        warm = subprocess.run([sys.executable, "-m", "antishuffle.apps.cli", "warmup", "--quiet"],
                              capture_output=True, text=True, env=_env(cache), timeout=1800)
        warmup_s = time.perf_counter() - t0
        if warm.returncode != 0:
            return {"error": f"warmup exit {warm.returncode}: {warm.stderr.strip()[-300:]}", "cold_s": None,
                    "warm_s": None}
        cold = time_to_ready(cache)
        warm_runs = [time_to_ready(cache) for _ in range(rounds)]
        no_warmup = time_to_ready(cold_cache)
    warm_s = [r["ready_s"] for r in warm_runs if "ready_s" in r]
    return {"warmup_s": warmup_s, "cold_s": cold.get("ready_s"), "warm_s": statistics.median(warm_s) if warm_s else None,
            "warm_s_runs": warm_s, "no_warmup_s": no_warmup.get("ready_s"),
            "kernels": {"cold": cold.get("kernels") or cold.get("error"),
                        "no_warmup": no_warmup.get("kernels") or no_warmup.get("error")},
            "command": " ".join(ecu_command()), "load_average_after": load_average()}


def report(r: dict) -> list[str]:
    if r.get("error"):
        return ["ECU start-up", f"  failed: {r['error']}"]

    def f(v):
        return "n/a" if v is None else f"{v:.2f} s"
    return ["ECU start-up (process start -> ready; a new numba cache directory)",
            f"  antishuffle warmup (install time) {f(r['warmup_s'])}; then the first start {f(r['cold_s'])}, "
            f"the next {f(r['warm_s'])}; without the warm-up {f(r['no_warmup_s'])} (reference backend, "
            f"nothing compiled); load {r['load_average_after']}"]


def main(argv: list[str] | None = None) -> int:
    return standalone_main(__doc__, run, report, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main))
