"""The Dask engine on a real cluster: a `dask scheduler` and two `dask worker` processes on
127.0.0.1, started and stopped by pid.  Runs there give exactly what the same runs give in
this process, a worker killed mid-run loses no job, and `antishuffle batch` on the cluster
writes the figures a local batch writes."""

from __future__ import annotations

import json
import time

import pytest

from antishuffle.apps.cli import main as cli_main
from antishuffle.apps.engine import Engine, Job, run_local, task_sizes
from antishuffle.apps.suites import load_suite
from plant_sim.scenario import load_scenario

from conftest import DaskProcesses  # noqa: E402  (tests/tuning/conftest.py)


def _scenarios(tiny_suite):
    return [load_scenario(p) for p in load_suite(tiny_suite).scenario_paths()] + [load_scenario("paper")]


def _same(remote, local):
    assert len(remote) == len(local)
    for a, b in zip(remote, local):
        assert (a.scenario, a.controller, a.seed) == (b.scenario, b.controller, b.seed)
        assert a.segments == b.segments
        assert a.changes == b.changes and a.switch_ok == b.switch_ok
        assert a.compensation_rms_nm == b.compensation_rms_nm
        assert (a.command_abs_counts == b.command_abs_counts).all()


@pytest.mark.parametrize("jobs, chunk, workers, sizes", [
    (12, 4, 2, [3, 3, 3, 3]),      # 4+4+4 would leave one worker a third of the batch alone
    (400, 4, 2, [4] * 100),
    (13, 4, 2, [4, 3, 3, 3]),
    (3, 4, 2, [2, 1]),
    (1, 4, 2, [1]),
    (7, 1, 2, [1] * 7),
    (5, 4, 1, [3, 2]),
    (0, 4, 2, []),
])
def test_tasks_are_balanced_over_the_workers(jobs, chunk, workers, sizes):
    assert task_sizes(jobs, chunk, workers) == sizes
    assert sum(sizes) == jobs and all(s <= chunk for s in sizes)


def test_runs_on_the_cluster_equal_a_local_run(dask_cluster, settings, tiny_suite):
    jobs = [Job(sc, "table-I", mode, seed) for sc in _scenarios(tiny_suite) for mode in ("none", "alqt")
            for seed in (1, 2)]
    with Engine(dask_cluster.address, chunk=1) as engine:
        assert engine.worker_count() == 2
        engine.put_settings("table-I", settings)
        remote, stats = engine.run(jobs)
    _same(remote, run_local(jobs, {"table-I": settings}))
    assert len({r.worker for r in remote}) == 2          # both workers ran jobs
    assert stats.jobs == len(jobs) and stats.simulated_s == pytest.approx(sum(j.scenario.duration_s for j in jobs))


def test_batch_subcommand_on_the_cluster_equals_a_local_batch(dask_cluster, tmp_path, tiny_suite):
    common = ["batch", "--scenario", "paper", "--suite", str(tiny_suite), "--seeds", "2", "--controllers", "alqt",
              "--no-progress"]
    assert cli_main(common + ["--scheduler", dask_cluster.address, "--json", str(tmp_path / "remote.json")]) == 0
    assert cli_main(common + ["--workers", "1", "--json", str(tmp_path / "local.json")]) == 0
    remote, local = (json.loads((tmp_path / f"{k}.json").read_text()) for k in ("remote", "local"))
    assert remote["workers"] == 2 and local["workers"] == 1
    assert remote["suites"] == local["suites"]
    assert remote["runs"] == local["runs"] == 2 * 2 * (1 + len(load_suite(tiny_suite).scenario_paths()))


def test_a_worker_killed_mid_run_loses_no_job(tmp_path, settings):
    procs = DaskProcesses(tmp_path, workers=2)
    try:
        paper = load_scenario("paper")
        jobs = [Job(paper, "s", "alqt", seed) for seed in range(1, 25)]
        with Engine(procs.address, chunk=1) as engine:
            engine.put_settings("s", settings)
            futures = engine.submit(jobs)
            deadline = time.monotonic() + 120
            while not any(f.done() for f in futures):
                assert time.monotonic() < deadline, "no job finished"
                time.sleep(0.01)
            procs.kill(procs.workers[0])
            left_at_kill = sum(not f.done() for f in futures)
            results = engine.gather(futures)
        assert left_at_kill > 0, "the batch ended before the kill: not a mid-run kill"
        _same(results, run_local(jobs, {"s": settings}))
    finally:
        procs.stop()
