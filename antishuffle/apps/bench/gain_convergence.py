"""How fast the receding-horizon gain converges with the horizon N: the numbers behind
``horizon_steps`` in config/ecu.toml.

    python -m antishuffle.apps.bench.gain_convergence [--closed-loop] [--json FILE]

For each Table I weight set, at the operating point of its road's tip-in in the `paper`
scenario (quasi-static at 90 Nm; vehicle speed 5.0 / 9.2 / 12.7 m/s on dry / wet / cobble,
as the scenario has it open loop), discretized with the ZOH at 20 ms, it prints

    ||L_N - L_inf|| / ||L_inf||     first feedback gain of ecu.rhlqt.first_move against the
                                    infinite-horizon gain (scipy solve_discrete_are,
                                    L_inf = (R + B'PB)^-1 B'PA), Frobenius norm
    rho(Ad - Bd L_N)                spectral radius of the loop closed with L_N
    time                            median wall time of one first_move call (1 BLAS thread)

``--closed-loop`` also runs ALQT on the `paper` scenario with N = 10, 25, 100 and prints the
per-road metrics (about 4 s per run).  It asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.linalg import solve_discrete_are

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import compute_metrics
from antishuffle.command import run_cli
from antishuffle.physics.driveline import quasi_static_state, slip_ratio
from antishuffle.resources import config_file
from antishuffle.runtime import limit_blas_threads
from ecu.config import load_ecu_settings
from ecu.linearize import input_matrix, jacobian, output_matrix, zero_order_hold
from ecu.rhlqt import first_move
from plant_sim.scenario import load_scenario

HORIZONS = (5, 10, 15, 20, 25, 30, 50, 100)
PAPER_TIP_IN_SPEED_M_S = {"dry": 5.0, "wet": 9.2, "cobble": 12.7}
PAPER_TIP_IN_TORQUE_NM = 90.0


def _median_time_us(fn, repeats: int = 20) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        times.append(time.perf_counter_ns() - t0)
    return float(np.median(times)) / 1e3


def gain_table(settings) -> dict[str, list[tuple[int, float, float, float]]]:
    p = settings.params
    c = output_matrix(p)
    b = input_matrix(p)
    table = {}
    for regime in settings.regimes:
        tyre = settings.roads[regime.road_model].tyre
        x0 = quasi_static_state(PAPER_TIP_IN_SPEED_M_S[regime.road_model], PAPER_TIP_IN_TORQUE_NM, tyre, p)
        slip = slip_ratio(x0.wheel_speed_rad_s, x0.vehicle_speed_m_s, p.wheel_radius_m)
        a = jacobian(x0.wheel_speed_rad_s, x0.vehicle_speed_m_s, tyre.slope(slip), p)
        ad, bd, _ = zero_order_hold(a, b, settings.period_s)
        q, r, f = regime.output_weight, regime.input_weight, regime.terminal_weight
        p_inf = solve_discrete_are(ad, bd, c.T @ q @ c, r)
        l_inf = np.linalg.solve(r + bd.T @ p_inf @ bd, bd.T @ p_inf @ ad)
        rows = [(0, 0.0, float(np.abs(np.linalg.eigvals(ad - bd @ l_inf)).max()), float("nan"))]
        for n in HORIZONS:
            l_n = first_move(ad, bd, c, q, r, f, n).feedback
            rel = float(np.linalg.norm(l_n - l_inf) / np.linalg.norm(l_inf))
            rho = float(np.abs(np.linalg.eigvals(ad - bd @ l_n)).max())
            us = _median_time_us(lambda: first_move(ad, bd, c, q, r, f, n))
            rows.append((n, rel, rho, us))
        table[regime.name] = rows
    return table


def print_gain_table(table) -> None:
    names = list(table)
    print("||L_N - L_inf|| / ||L_inf||  (rho = spectral radius of Ad - Bd L_N; time of one first_move)")
    print("   N  " + "  ".join(f"{name:>24s}" for name in names))
    for i, (n, *_rest) in enumerate(table[names[0]]):
        label = " inf" if n == 0 else f"{n:4d}"
        cells = []
        for name in names:
            _, rel, rho, us = table[name][i]
            cells.append(f"{rel:9.2e} rho {rho:.4f}" + ("" if n == 0 else f" {us:4.0f}us"))
        print(f"{label}  " + "  ".join(f"{cell:>24s}" for cell in cells))


def closed_loop_table(settings, horizons=(10, 25, 100)) -> None:
    scenario = load_scenario("paper")
    print("\nALQT on `paper` (seed of the scenario): residual_rms [m/s^2] / speed_err_rms [m/s]")
    for n in horizons:
        run = run_closed_loop(scenario, dataclasses.replace(settings, horizon_steps=n), "alqt")
        metrics = compute_metrics(run, settings.regimes)
        cells = "  ".join(f"{road}: {m['residual_rms']:.4f} / {m['speed_err_rms']:.4f}"
                          for road, m in metrics.items())
        print(f"  N={n:4d}  {cells}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--closed-loop", action="store_true", help="also run ALQT with N = 10, 25, 100")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the gain table as JSON")
    args = parser.parse_args()
    limit_blas_threads()
    settings = load_ecu_settings(config_file("ecu.toml"))
    table = gain_table(settings)
    print_gain_table(table)
    if args.json:
        # per regime, per horizon N ("inf": the DARE gain itself)
        rows = {name: {("inf" if n == 0 else str(n)): {"relative_gain_error": rel, "spectral_radius": rho,
                                                       "first_move_us": None if n == 0 else us}
                       for n, rel, rho, us in table[name]} for name in table}
        args.json.write_text(json.dumps({"horizon_steps": settings.horizon_steps, "regimes": rows}, indent=2) + "\n")
    if args.closed_loop:
        closed_loop_table(settings)


if __name__ == "__main__":
    sys.exit(run_cli(main))
