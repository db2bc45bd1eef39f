"""Many closed-loop runs at once: scenarios x controllers x noise seeds over worker processes.

    python -m antishuffle.apps.batch [--scenario paper] [--seeds 100] [--controllers all] [--workers N]

Each job is one ``run_closed_loop`` (the path of ``antishuffle simulate``) followed by its
metrics; jobs go to a pool of ``spawn``-ed worker processes (one per core by default; spawn,
not fork: nothing of the parent -- threads, BLAS state, a Zenoh session -- is inherited).
Every worker pins BLAS to one thread and loads the compiled kernels once, before its first
job.  The result carries the metrics of every job and how fast the batch ran: simulated
seconds per wall second, measured from the moment the workers are ready (``start_up_s``
is reported apart), and the peak resident memory of the parent and of the largest worker.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import os
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import compute_metrics
from antishuffle.physics import _kernels as phys_kernels
from antishuffle.resources import config_file
from antishuffle.runtime import limit_blas_threads
from ecu import _kernels as ecu_kernels
from ecu.config import load_ecu_settings
from ecu.controller import available_modes
from plant_sim.scenario import load_scenario


@dataclass(frozen=True)
class BatchJob:
    scenario: str          # name in config/scenarios or a path
    controller: str
    seed: int | None = None      # sensor-noise seed (None: the scenario's)


@dataclass
class BatchResult:
    jobs: list[BatchJob]
    metrics: list[dict]                  # per job: road -> metric name -> value (compute_metrics)
    simulated_s: float                   # sum of the jobs' scenario durations
    wall_s: float                        # from workers ready to the last result
    start_up_s: float                    # starting the workers (imports, kernels loaded)
    workers: int
    job_compute_s: list[float] = field(default_factory=list)   # per job, inside its worker
    parent_peak_rss_kb: int = 0          # the calling process, over its whole life so far
    worker_peak_rss_kb: int = 0          # the largest worker's peak (each reports its own)

    @property
    def sim_s_per_s(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def sim_s_per_s_with_start_up(self) -> float:
        total = self.wall_s + self.start_up_s
        return self.simulated_s / total if total > 0 else float("nan")


# -- worker side ----------------------------------------------------------------------------
_WORKER: dict = {}


def _init_worker(ecu_config: str | None, backend: str) -> None:
    # A spawned worker imported this module to find this function: the imports are paid in
    # the start-up, not by the first job.
    limit_blas_threads()
    _WORKER["settings"] = load_ecu_settings(Path(ecu_config) if ecu_config else config_file("ecu.toml"))
    _WORKER["backend"] = backend
    _WORKER["scenarios"] = {}
    if backend != "reference":
        ecu_kernels.ensure_compiled()
        phys_kernels.ensure_compiled()


def _ready(hold_s: float) -> int:
    time.sleep(hold_s)   # held, so that the next ping goes to another worker
    return os.getpid()


def _run_job(job: BatchJob) -> tuple[dict, float, float, int]:
    """(metrics, simulated seconds, compute seconds, this worker's peak RSS in KiB)."""
    t0 = time.perf_counter()
    scenarios = _WORKER["scenarios"]
    if job.scenario not in scenarios:
        scenarios[job.scenario] = load_scenario(job.scenario)
    scenario = scenarios[job.scenario]
    settings = _WORKER["settings"]
    trace = run_closed_loop(scenario, settings, job.controller, seed=job.seed, backend=_WORKER["backend"])
    metrics = compute_metrics(trace, settings.regimes)
    return (metrics, scenario.duration_s, time.perf_counter() - t0,
            resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


# -- parent side ----------------------------------------------------------------------------
def make_jobs(scenario: str, controllers: list[str], seeds: list[int]) -> list[BatchJob]:
    return [BatchJob(scenario, controller, seed) for seed in seeds for controller in controllers]


def run_batch(jobs: list[BatchJob], *, workers: int | None = None, ecu_config: Path | None = None,
              backend: str = "auto") -> BatchResult:
    """Run ``jobs`` on ``workers`` processes (default: the CPUs this process may use)."""
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    workers = max(1, min(workers, len(jobs))) if jobs else 1
    if backend != "reference":
        # compile once here (or find the cache): workers then load the kernels, none compiles
        ecu_kernels.ensure_compiled()
        phys_kernels.ensure_compiled()
    context = multiprocessing.get_context("spawn")
    t_start = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=context, initializer=_init_worker,
            initargs=(str(ecu_config) if ecu_config else None, backend)) as pool:
        # a round trip to every worker: all started and initialized before the clock runs
        seen: set[int] = set()
        for _ in range(10):
            seen.update(pool.map(_ready, [0.2] * workers))
            if len(seen) >= workers:
                break
        start_up_s = time.perf_counter() - t_start
        t0 = time.perf_counter()
        chunk = max(1, len(jobs) // (8 * workers))
        outcomes = list(pool.map(_run_job, jobs, chunksize=chunk))
        wall_s = time.perf_counter() - t0
    return BatchResult(
        jobs=list(jobs), metrics=[o[0] for o in outcomes], simulated_s=float(sum(o[1] for o in outcomes)),
        wall_s=wall_s, start_up_s=start_up_s, workers=workers, job_compute_s=[o[2] for o in outcomes],
        parent_peak_rss_kb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        worker_peak_rss_kb=max((o[3] for o in outcomes), default=0))


def summarize(result: BatchResult, metric: str = "residual_rms") -> dict[str, dict[str, tuple[float, float]]]:
    """controller -> road -> (mean, std) of ``metric`` over the seeds."""
    values: dict[str, dict[str, list[float]]] = {}
    for job, metrics in zip(result.jobs, result.metrics):
        for road, m in metrics.items():
            if m.get(metric) is not None:
                values.setdefault(job.controller, {}).setdefault(road, []).append(m[metric])
    return {c: {road: (float(np.mean(v)), float(np.std(v))) for road, v in roads.items()}
            for c, roads in values.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--controllers", default="all", help="comma-separated, or all (default)")
    parser.add_argument("--seeds", type=int, default=10, help="noise seeds 1..N (default 10)")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--backend", choices=("auto", "fast", "reference"), default="auto")
    parser.add_argument("--metric", default="residual_rms")
    args = parser.parse_args(argv)
    modes = available_modes(load_ecu_settings(config_file("ecu.toml")))
    controllers = modes if args.controllers == "all" else args.controllers.split(",")
    unknown = [c for c in controllers if c not in modes]
    if unknown:
        print(f"error: unknown controller(s) {', '.join(unknown)} (known: {', '.join(modes)})", file=sys.stderr)
        return 2
    result = run_batch(make_jobs(args.scenario, controllers, list(range(1, args.seeds + 1))),
                       workers=args.workers, backend=args.backend)
    print(f"{len(result.jobs)} runs on {result.workers} workers: {result.simulated_s:.0f} simulated s in "
          f"{result.wall_s:.2f} s = {result.sim_s_per_s:.0f} simulated s per wall s "
          f"(start-up {result.start_up_s:.2f} s; peak RSS parent {result.parent_peak_rss_kb / 1024:.0f} MiB, "
          f"worker {result.worker_peak_rss_kb / 1024:.0f} MiB)")
    for controller, roads in summarize(result, args.metric).items():
        cells = "  ".join(f"{road} {mean:.4f} +- {std:.4f}" for road, (mean, std) in roads.items())
        print(f"  {args.metric} {controller:12s} {cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
