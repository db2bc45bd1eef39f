"""What every benchmark reports with its figures: the machine, and samples as percentiles."""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import platform
import resource
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_info


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def cpu_stall_us() -> int | None:
    """Total time (us) in which some task waited for a CPU, since boot (Linux PSI); None
    without /proc/pressure/cpu."""
    try:
        some = Path("/proc/pressure/cpu").read_text().splitlines()[0]
    except (OSError, IndexError):
        return None
    return int(some.rsplit("total=", 1)[1])


def children_cpu_s() -> float:
    """CPU seconds (user + system) of this process's children that have been waited for."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


class CpuPressure:
    """The share of wall time in which some task waited for a CPU, between ``start()`` and
    ``stop()``: the load other jobs put on this machine while something was measured."""

    def __init__(self) -> None:
        self._start: tuple[float, int] | None = None
        self.share: float | None = None

    def start(self) -> CpuPressure:
        stall = cpu_stall_us()
        self._start = None if stall is None else (time.monotonic(), stall)
        return self

    def stop(self) -> float | None:
        stall = cpu_stall_us()
        if self._start is not None and stall is not None:
            elapsed = time.monotonic() - self._start[0]
            self.share = (stall - self._start[1]) / 1e6 / elapsed if elapsed > 0 else None
        return self.share


def machine() -> dict:
    """CPU model, cores (online and usable by this process), BLAS (threadpoolctl), versions,
    and the load average: the load other jobs put on the machine while this one measured."""
    blas = [{"library": i.get("internal_api"), "version": i.get("version"), "threads": i.get("num_threads"),
             "kernel": i.get("architecture"), "threading_layer": i.get("threading_layer")}
            for i in threadpool_info() if i.get("user_api") == "blas"]
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "cpu": cpu_model(), "cores": os.cpu_count(), "usable_cores": affinity,
        "arch": platform.machine(), "kernel": platform.release(),
        "python": platform.python_version(), "numpy": _version("numpy"), "scipy": _version("scipy"),
        "numba": _version("numba"), "blas": blas, "load_average_1_5_15": load_average(),
    }


def describe_machine(m: dict) -> str:
    blas = ", ".join(f"{b['library']} {b['version']} ({b['kernel']} kernel, {b['threads']} thread"
                     f"{'s' if b['threads'] != 1 else ''})" for b in m["blas"]) or "none found"
    return (f"{m['cpu']}, {m['cores']} cores ({m['usable_cores']} usable), {m['arch']} Linux {m['kernel']}; "
            f"Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, numba {m['numba']}; BLAS: {blas}; "
            f"load average {m['load_average_1_5_15']}")


def print_and_save(result: dict, report_lines: list[str], json_path: Path | None) -> None:
    """What every benchmark script ends with: the machine, its report, its JSON on request."""
    print("machine: " + describe_machine(machine()))
    print("\n".join(report_lines))
    if json_path:
        json_path.write_text(json.dumps(result, indent=2) + "\n")


def standalone_main(doc: str, run: Callable[[bool], dict], report: Callable[[dict], list[str]],
                    argv: Sequence[str] | None = None) -> int:
    """The command line of a benchmark run alone (``python -m antishuffle.apps.bench.<name>``):
    ``--quick`` (small sizes) and ``--json FILE``; prints the machine and the report."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (the CI smoke)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write every figure as JSON")
    args = parser.parse_args(argv)
    result = run(args.quick)
    print_and_save(result, report(result), args.json)
    return 0


def percentiles(samples: Sequence[float]) -> dict:
    """n, p50, p99, max (and mean) of ``samples``, in their unit; None entries if empty."""
    arr = np.asarray(samples, dtype=float)
    if arr.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None, "mean": None}
    p50, p99 = np.percentile(arr, [50, 99])
    return {"n": int(arr.size), "p50": float(p50), "p99": float(p99), "max": float(arr.max()),
            "mean": float(arr.mean())}


def time_calls_us(fn: Callable[[], object], repeats: int) -> list[float]:
    """Wall time of each of ``repeats`` calls of ``fn``, in microseconds."""
    out = []
    clock = time.perf_counter_ns
    for _ in range(repeats):
        t0 = clock()
        fn()
        out.append((clock() - t0) / 1e3)
    return out


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def fmt_stats(s: dict | None, unit: str = "us", digits: int = 0) -> str:
    if not s or s.get("p50") is None:
        return "n/a"
    return (f"median {s['p50']:.{digits}f} {unit}, p99 {s['p99']:.{digits}f} {unit}, max {s['max']:.{digits}f} {unit}"
            f" (n={s['n']})")


def fifo_child_json(code: str, priority: int = 50, timeout_s: float = 600.0) -> dict:
    """Run ``python -c code`` under SCHED_FIFO ``priority`` (chrt, as the ECU with
    realtime_priority) and return the JSON object its last output line holds, or
    ``{"skipped": why}``."""
    chrt = shutil.which("chrt")
    if chrt is None:
        return {"skipped": "chrt (util-linux) not installed"}
    try:
        proc = subprocess.run([chrt, "-f", str(priority), sys.executable, "-c", code], capture_output=True,
                              text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"skipped": "timed out"}
    if proc.returncode != 0:
        return {"skipped": f"SCHED_FIFO not available here: {proc.stderr.strip()[-300:]}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])
