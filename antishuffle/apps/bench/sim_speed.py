"""Simulation speed (simulated s per wall s): the plant alone, one closed loop, a batch.

The plant alone, one closed-loop `paper` run, and a batch of runs over worker processes;
also the peak memory of the batch.

    python -m antishuffle.apps.bench.sim_speed [--quick] [--json FILE]

    plant_x_realtime          Plant (eq. 1 + rigid twin, RK4 at 0.5 ms) over the paper
                              scenario, one ``advance`` call per 20 ms ECU period, as the
                              closed loop calls it; ``..._single_call``: the whole run in one
    closed_loop_x_realtime    run_closed_loop(paper, alqt) with its trace, median of runs
    batch_sim_s_per_s         antishuffle.apps.batch: seeds x controllers on one worker per core,
                              from workers ready to the last metrics (start-up apart)
    *_reference_*             the same with the readable backends, for the speed-up ratios
"""

from __future__ import annotations

import sys
import time

import numpy as np

from antishuffle.apps.batch import make_jobs, run_batch
from antishuffle.apps.bench.common import ratio, standalone_main
from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.command import run_cli
from antishuffle.resources import config_file
from antishuffle.runtime import limit_blas_threads
from ecu.config import load_ecu_settings
from ecu.controller import MODE_NONE, available_modes
from plant_sim.plant import Plant
from plant_sim.scenario import load_scenario


_BEST: dict[str, float] = {}


def _median_x_realtime(fn, simulated_s: float, repeats: int, name: str = "") -> float:
    """Median over ``repeats`` runs (the best one is kept in _BEST[name]: what the code does
    when the machine's other jobs leave it a whole core)."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        rates.append(simulated_s / (time.perf_counter() - t0))
    if name:
        _BEST[name] = float(max(rates))
    return float(np.median(rates))


def plant_speed(scenario, repeats: int, reference_steps: int) -> dict:
    h = scenario.plant_step_s
    n_steps = round(scenario.duration_s / h)
    per_period = round(0.02 / h)

    def per_period_calls():
        plant = Plant(scenario, backend="fast")
        for _ in range(n_steps // per_period):
            plant.advance(per_period, 0.0)

    def single_call():
        Plant(scenario, backend="fast").advance(n_steps, 0.0)

    def reference():
        plant = Plant(scenario, backend="reference")
        for _ in range(reference_steps):
            plant.step(0.0)

    per_period_calls()
    fast = _median_x_realtime(per_period_calls, scenario.duration_s, repeats, "plant_x_realtime")
    single = _median_x_realtime(single_call, scenario.duration_s, repeats, "plant_x_realtime_single_call")
    ref = _median_x_realtime(reference, reference_steps * h, max(1, repeats // 3))
    return {"plant_x_realtime": fast, "plant_x_realtime_single_call": single, "plant_reference_x_realtime": ref,
            "plant_speedup": ratio(fast, ref)}


def closed_loop_speed(scenario, settings, repeats: int) -> dict:
    run_closed_loop(scenario, settings, "alqt")
    fast = _median_x_realtime(lambda: run_closed_loop(scenario, settings, "alqt"), scenario.duration_s, repeats,
                              "closed_loop_x_realtime")
    ref = _median_x_realtime(lambda: run_closed_loop(scenario, settings, "alqt", backend="reference"),
                             scenario.duration_s, 1)
    return {"closed_loop_x_realtime": fast, "closed_loop_reference_x_realtime": ref,
            "closed_loop_speedup": ratio(fast, ref)}


def batch_speed(settings, seeds: int) -> dict:
    controllers = [m for m in available_modes(settings) if m != MODE_NONE]
    result = run_batch(make_jobs("paper", controllers, list(range(1, seeds + 1))))
    return {"batch_sim_s_per_s": result.sim_s_per_s,
            "batch": {"runs": len(result.jobs), "seeds": seeds, "controllers": controllers,
                      "workers": result.workers, "simulated_s": result.simulated_s, "wall_s": result.wall_s,
                      "start_up_s": result.start_up_s,
                      "sim_s_per_s_with_start_up": result.sim_s_per_s_with_start_up,
                      "job_compute_s_median": float(np.median(result.job_compute_s)),
                      "parent_peak_rss_mib": result.parent_peak_rss_kb / 1024,
                      "worker_peak_rss_mib": result.worker_peak_rss_kb / 1024}}


def run(quick: bool = False) -> dict:
    limit_blas_threads()
    settings = load_ecu_settings(config_file("ecu.toml"))
    scenario = load_scenario("paper")
    out = {"sizes": {"repeats": 3 if quick else 9, "batch_seeds": 3 if quick else 100}}
    out.update(plant_speed(scenario, repeats=3 if quick else 9, reference_steps=1000 if quick else 4000))
    out.update(closed_loop_speed(scenario, settings, repeats=3 if quick else 9))
    out.update(batch_speed(settings, seeds=3 if quick else 100))
    out["best_of_repeats"] = dict(_BEST)
    return out


def report(r: dict) -> list[str]:
    b = r["batch"]
    best = r.get("best_of_repeats", {})
    return [
        "Simulation speed (simulated s per wall s)",
        f"  plant alone (eq. 1 + rigid twin, RK4 0.5 ms), median: {r['plant_x_realtime']:.0f}x real time "
        f"per 20 ms call, "
        f"{r['plant_x_realtime_single_call']:.0f}x in one call; "
        f"reference floats {r['plant_reference_x_realtime']:.1f}x "
        f"(x{r['plant_speedup']:.0f}); best run {best.get('plant_x_realtime', float('nan')):.0f}x / "
        f"{best.get('plant_x_realtime_single_call', float('nan')):.0f}x",
        f"  closed loop, one paper run (alqt, with trace), median: {r['closed_loop_x_realtime']:.0f}x real time; "
        f"reference backends {r['closed_loop_reference_x_realtime']:.1f}x (x{r['closed_loop_speedup']:.0f}); "
        f"best run {best.get('closed_loop_x_realtime', float('nan')):.0f}x",
        f"  batch: {b['runs']} runs ({b['seeds']} seeds x {len(b['controllers'])} controllers) on {b['workers']} "
        f"workers: {r['batch_sim_s_per_s']:.0f} simulated s per wall s ({b['sim_s_per_s_with_start_up']:.0f} with the "
        f"{b['start_up_s']:.1f} s start-up); peak RSS of the largest worker {b['worker_peak_rss_mib']:.0f} MiB "
        f"(this process: {b['parent_peak_rss_mib']:.0f} MiB)",
    ]


def main(argv: list[str] | None = None) -> int:
    return standalone_main(__doc__, run, report, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main))
