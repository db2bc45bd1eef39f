"""Closed-loop evaluations on Dask distributed: the engine under ``antishuffle tune`` and
``antishuffle batch``.

A job is one closed-loop run -- a scenario, an ECU configuration, a controller mode, a noise
seed -- and the figures computed from its trace (``evaluate``): the metrics of every road
segment, which roads each metrics window saw, how fast the switch followed each road
change, and the distribution of the commands (|compensation| and its change per cycle).
Only those figures travel back; the trace stays on the worker.

``Engine`` runs jobs on a ``LocalCluster`` (worker processes with one thread each, bound to
127.0.0.1, no dashboards) or, given ``scheduler="tcp://HOST:PORT"``, on an existing cluster
of ``dask scheduler`` / ``dask worker`` processes.  Tasks carry the resolved ``Scenario``
and ``EcuSettings`` objects, so a worker needs the package but no configuration files; an
ECU configuration is sent to the workers once and shared by all its jobs.  Every worker
pins BLAS to one thread and loads the compiled kernels once, in a worker plugin, so that a
worker that joins or is restarted later is set up the same way.  Dask recomputes the tasks
of a worker that dies, so a killed worker loses no job; a job that fails on its own
(a bad scenario) fails its batch with the job named.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from distributed import Client, LocalCluster, as_completed
from distributed.diagnostics.plugin import WorkerPlugin

from antishuffle.apps.closed_loop import load_compiled_loop, run_closed_loop
from antishuffle.apps.metrics import (WINDOW_S, compute_metrics, correct_regime_fraction, segment_bounds,
                                      segment_road, window_roads)
from antishuffle.physics import _kernels as phys_kernels
from antishuffle.runtime import limit_blas_threads
from ecu import _kernels as ecu_kernels

# Bins of the command histograms: 0.25 Nm up to 200 Nm (the last bin takes everything above).
COMMAND_BIN_NM = 0.25
COMMAND_BINS = 800


@dataclass(frozen=True)
class Job:
    scenario: object            # plant_sim.scenario.Scenario (resolved: no file access on the worker)
    settings_key: str           # which ECU configuration (Engine.put_settings)
    controller: str
    seed: int | None = None     # sensor-noise seed (None: the scenario's)

    @property
    def label(self) -> str:
        return f"{self.scenario.name}/{self.controller}/seed {self.seed}/{self.settings_key}"


@dataclass(frozen=True)
class RoadChange:
    """A change of road under the car and how fast the switch followed it."""

    at_s: float
    from_road: str
    to_road: str
    during_tip_in: bool          # within the metrics window of a tip-in
    delay_s: float | None        # to the first period with the new road's weight set; None: never


@dataclass
class JobResult:
    scenario: str
    controller: str
    seed: int | None
    settings_key: str
    simulated_s: float
    segments: dict[str, dict]                 # segment key -> metric name -> value (compute_metrics)
    segment_roads: dict[str, str]             # segment key -> road id
    window_roads: dict[str, tuple[str, ...]]  # segment key -> roads under the car in its window
    changes: list[RoadChange]
    switch_ok: float | None                   # over the whole run
    compensation_rms_nm: float
    command_abs_counts: np.ndarray            # histogram of |compensation| per cycle
    command_step_counts: np.ndarray           # histogram of |compensation change| per cycle
    compute_s: float = 0.0
    worker: str = ""

    @property
    def compensation_max_abs_nm(self) -> float:
        return _histogram_top(self.command_abs_counts)


def _histogram_top(counts: np.ndarray) -> float:
    nz = np.flatnonzero(counts)
    return float((nz[-1] + 1) * COMMAND_BIN_NM) if nz.size else 0.0


def _command_histogram(values: np.ndarray) -> np.ndarray:
    index = np.minimum((np.abs(values) / COMMAND_BIN_NM).astype(np.int64), COMMAND_BINS - 1)
    return np.bincount(index, minlength=COMMAND_BINS)


def road_changes(trace, segments: dict[str, dict]) -> list[RoadChange]:
    """Every road change of the run and the switch's delay after it: the ``switch_delay_s``
    of the segment the change starts (``segments`` from ``compute_metrics``)."""
    out = []
    bounds = segment_bounds(trace)
    for (old_key, _, _), (key, start, _) in zip(bounds, bounds[1:]):
        during = any(tip <= start < tip + WINDOW_S for tip in trace.tip_ins_s)
        out.append(RoadChange(start, segment_road(old_key, trace.road_ids), segment_road(key, trace.road_ids),
                              during, segments[key].get("switch_delay_s")))
    return out


def evaluate(job: Job, settings) -> JobResult:
    """Run one job and reduce its trace to a ``JobResult`` (what a worker does)."""
    t0 = time.perf_counter()
    trace = run_closed_loop(job.scenario, settings, job.controller, seed=job.seed)
    segments = compute_metrics(trace, settings.regimes)
    u = trace.ecu_compensation_nm
    steps = np.diff(u, prepend=0.0)
    return JobResult(
        scenario=job.scenario.name, controller=job.controller, seed=job.seed, settings_key=job.settings_key,
        simulated_s=float(job.scenario.duration_s),
        segments=segments,
        segment_roads={key: segment_road(key, trace.road_ids) for key, _, _ in segment_bounds(trace)},
        window_roads=window_roads(trace),
        changes=road_changes(trace, segments),
        switch_ok=correct_regime_fraction(trace, settings.regimes),
        compensation_rms_nm=float(np.sqrt(np.mean(np.square(u)))) if u.size else 0.0,
        command_abs_counts=_command_histogram(u), command_step_counts=_command_histogram(steps),
        compute_s=time.perf_counter() - t0, worker=f"{socket.gethostname()}:{os.getpid()}")


def _evaluate_chunk(jobs: Sequence[Job], settings) -> list[JobResult]:
    return [evaluate(job, settings) for job in jobs]


def _setup_process() -> None:
    """What every worker does once: one BLAS thread, the compiled kernels loaded."""
    limit_blas_threads()
    if phys_kernels.AVAILABLE:
        ecu_kernels.ensure_compiled()
        phys_kernels.ensure_compiled()
        load_compiled_loop()


class _SetUp(WorkerPlugin):
    """Registered with every client: runs ``_setup_process`` on each worker, also on one that
    joins or is restarted later."""

    name = "antishuffle-setup"

    def setup(self, worker) -> None:
        _setup_process()


@dataclass
class RunStats:
    """How a batch of jobs ran: simulated seconds per wall second, from the first submit."""

    jobs: int = 0
    simulated_s: float = 0.0
    wall_s: float = 0.0
    compute_s: list[float] = field(default_factory=list)

    @property
    def sim_s_per_s(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else math.nan


class EngineError(RuntimeError):
    """The cluster cannot be reached or a job failed; the message says which and why."""


class Engine:
    """Dask distributed client (and, by default, its own LocalCluster) for closed-loop jobs.

    ``workers``: worker processes of the LocalCluster (default: the CPUs this process may use);
    ignored with ``scheduler``.  ``chunk``: jobs per task (more amortizes the per-task cost of
    Dask; fewer spreads a small batch over more workers).  Use as a context manager.
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None, *, chunk: int = 1,
                 connect_timeout_s: float = 30.0) -> None:
        t0 = time.perf_counter()
        self.chunk = max(1, chunk)
        self.cluster = None
        try:
            if scheduler:
                self.client = Client(scheduler, timeout=f"{connect_timeout_s}s")
            else:
                if workers is None:
                    workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
                _setup_process()   # compile here once (or find the cache): the workers then only load
                # every server on loopback and on a free port: the scheduler's HTTP server (health
                # and metrics only: no dashboard) would otherwise try 8787
                self.cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                                            host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                            scheduler_kwargs={"dashboard": False},
                                            silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
        except OSError as exc:
            raise EngineError(f"cannot reach the Dask scheduler {scheduler}: {exc} "
                              f"(start one with `dask scheduler --host 127.0.0.1`, or omit --scheduler "
                              f"for a local cluster)") from None
        self.client.register_plugin(_SetUp())
        self._settings: dict[str, object] = {}   # key -> future of the scattered settings
        self.start_up_s = time.perf_counter() - t0

    # -- context -------------------------------------------------------------------------------
    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    @property
    def address(self) -> str:
        return self.client.scheduler.address

    def worker_count(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    # -- settings ------------------------------------------------------------------------------
    def put_settings(self, key: str, settings) -> None:
        """Send the ECU settings ``settings`` to the cluster once, as ``key`` for later jobs."""
        self._settings[key] = self.client.scatter(settings, broadcast=False, hash=False)

    def forget_settings(self, key: str) -> None:
        self._settings.pop(key, None)

    # -- jobs ----------------------------------------------------------------------------------
    def submit(self, jobs: Sequence[Job]) -> list:
        """Submit ``jobs`` in tasks of up to ``chunk`` jobs of one ECU configuration, sized by
        ``task_sizes`` so that the workers finish together; returns the futures (each a list of
        results), in job order (use ``gather``)."""
        unknown = {j.settings_key for j in jobs} - set(self._settings)
        if unknown:
            raise KeyError(f"settings {sorted(unknown)} not put")
        workers = max(1, self.worker_count())
        futures = []
        i = 0
        while i < len(jobs):      # one run of consecutive jobs with the same configuration
            key = jobs[i].settings_key
            end = i + 1
            while end < len(jobs) and jobs[end].settings_key == key:
                end += 1
            for size in task_sizes(end - i, self.chunk, workers):
                futures.append(self.client.submit(_evaluate_chunk, list(jobs[i:i + size]), self._settings[key],
                                                  pure=False))
                futures[-1].antishuffle_first_job = jobs[i]
                i += size
        return futures

    def gather(self, futures: Sequence,
               progress: Callable[[int], None] | None = None) -> list[JobResult]:
        """Results of ``futures`` (from ``submit``) in job order; ``progress(n)`` after
        each finished task with the number of its jobs."""
        by_future = {f.key: i for i, f in enumerate(futures)}
        chunks: list[list[JobResult] | None] = [None] * len(futures)
        for future in as_completed(futures):
            index = by_future[future.key]
            try:
                chunks[index] = future.result()
            except Exception as exc:   # a job's own failure: name it
                first = futures[index].antishuffle_first_job
                raise EngineError(f"job {first.label} failed: {type(exc).__name__}: {exc}") from exc
            if progress is not None:
                progress(len(chunks[index]))
        return [r for chunk in chunks for r in chunk]

    def run(self, jobs: Sequence[Job], progress: Callable[[int], None] | None = None
            ) -> tuple[list[JobResult], RunStats]:
        """Run ``jobs``; results in job order and how fast they ran."""
        t0 = time.perf_counter()
        results = self.gather(self.submit(jobs), progress)
        wall = time.perf_counter() - t0
        return results, RunStats(len(results), float(sum(r.simulated_s for r in results)), wall,
                                 [r.compute_s for r in results])


def task_sizes(jobs: int, chunk: int, workers: int) -> list[int]:
    """Jobs per task for ``jobs`` jobs: at most ``chunk`` each, and a task count that is a
    multiple of ``workers`` where there are enough jobs, with sizes differing by at most one.
    (12 jobs in chunks of 4 on 2 workers as 4+4+4 leave one worker idle for a third of the
    batch; 3+3+3+3 do not.)"""
    if jobs <= 0:
        return []
    tasks = math.ceil(jobs / max(1, chunk))
    if jobs >= workers > 1:
        tasks = min(jobs, workers * math.ceil(tasks / workers))
    base, extra = divmod(jobs, tasks)
    return [base + 1] * extra + [base] * (tasks - extra)


def run_local(jobs: Iterable[Job], settings_by_key: dict) -> list[JobResult]:
    """The same jobs in this process, one after the other (the reference the tests compare with)."""
    _setup_process()
    return [evaluate(job, settings_by_key[job.settings_key]) for job in jobs]
