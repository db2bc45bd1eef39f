"""The ECU's 20 ms control step timed, against infinite-horizon peers (DARE, dlqr).

Operating point, Jacobian, ZOH, N-step Riccati, Kalman, RLS, switch -- everything
``AntiShuffleController.step`` does -- timed step by step.

    python -m antishuffle.apps.bench.control_step [--quick] [--json FILE]

The inputs are those of the `paper` run (recorded once from a closed loop) replayed with a
fresh controller each time.  Measured in the same run:

    control_step_us      the compiled step (backend "fast") at N = 10, 25, 50, 100
    reference_step_us    the readable numpy/scipy step (backend "reference") at the same N
    dare_step_us         the reference step with the N-step recursion replaced by an
                         infinite-horizon peer: scipy.linalg.solve_discrete_are + gain, and
                         python-control's dlqr (skipped if `control` is not installed)
    gain_us              the gain alone, on the run's linearizations: compiled N-step
                         recursion, rhlqt.first_move (numpy), DARE + gain, dlqr
    control_step_us_fifo the compiled step again in a child process under SCHED_FIFO
                         (chrt -f 50, as the ECU with realtime_priority): the compute time
                         without the preemption by other jobs that the first figure includes.
                         In bursts of FIFO_BURST steps with a pause: a SCHED_FIFO process that
                         runs 100 % for a second is stopped for 50 ms by the kernel's real-time
                         bandwidth limit (sched_rt_runtime_us), the 45 ms "outlier" this
                         figure used to show (docs/performance.md)

Nothing is asserted; ratios compare medians measured here, now.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import numpy as np
from scipy.linalg import solve_discrete_are

from antishuffle.apps.bench.common import fifo_child_json, fmt_stats, percentiles, ratio, standalone_main, time_calls_us
from antishuffle.command import run_cli
from antishuffle.resources import config_file
from antishuffle.runtime import limit_blas_threads
from ecu import _kernels as kern
from ecu.config import load_ecu_settings
from ecu.controller import AntiShuffleController, EcuInputs
from ecu.linearize import output_matrix
from ecu.rhlqt import first_move
from plant_sim.plant import Plant
from plant_sim.scenario import load_scenario
from plant_sim.sensors import sensor_model

HORIZONS = (10, 25, 50, 100)


def _setup():
    limit_blas_threads()
    return load_ecu_settings(config_file("ecu.toml")), load_scenario("paper")


def record_paper_inputs(settings, scenario, mode: str = "alqt"):
    """The ECU inputs of one closed-loop `paper` run (seeded sensor noise)."""
    plant = Plant(scenario)
    sensors = sensor_model(scenario, None, None)
    ctrl = AntiShuffleController(settings, mode)
    n_periods, per_period = scenario.periods(settings.period_s, (settings.source, "controller.period_s"))
    r = scenario.params.wheel_radius_m
    inputs = []
    for _ in range(n_periods):
        reading = sensors.read(plant.state)
        x = EcuInputs(reading.engine_speed_rad_s, reading.driven_wheel_speed_rad_s, reading.vehicle_speed_m_s(r),
                      scenario.demand.torque_nm(plant.time_s))
        inputs.append(x)
        plant.advance(per_period, ctrl.step(x).compensation_nm)
    return inputs


def scipy_dare_gain(ad, bd, q_state, r):
    """Infinite-horizon gain: P from solve_discrete_are, L = (R + B'PB)^-1 B'PA."""
    p = solve_discrete_are(ad, bd, q_state, r)
    return np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)


def dlqr_gain_or_none():
    try:  # python-control is optional (a test extra): the peer is skipped without it
        import control
    except ImportError:
        return None

    def dlqr_gain(ad, bd, q_state, r):
        k, _, _ = control.dlqr(ad, bd, q_state, r)
        return np.asarray(k)
    return dlqr_gain


def _infinite_horizon_controller(settings, mode, solver):
    class InfiniteHorizonController(AntiShuffleController):
        """The reference step, its N-step recursion replaced by an infinite-horizon solver."""

        def _feedback_gain(self, ad, bd, regime):
            c = self._c_cost
            return solver(ad, bd, c.T @ regime.output_weight @ c, regime.input_weight)

    return InfiniteHorizonController(settings, mode, backend="reference")


FIFO_BURST = 500        # SCHED_FIFO steps back to back, then FIFO_PAUSE_S: under 95 % of a CPU
FIFO_PAUSE_S = 0.02


def step_times_us(make_controller, inputs, n_steps: int, *, burst: int = 0) -> list[float]:
    """Time ``n_steps`` calls of step(): the recorded inputs replayed, a fresh controller per
    replay; one untimed replay first (first calls, caches).  ``burst``: pause FIFO_PAUSE_S
    after every ``burst`` steps."""
    ctrl = make_controller()
    for x in inputs[: min(len(inputs), 50)]:
        ctrl.step(x)
    times: list[float] = []
    clock = time.perf_counter_ns
    while len(times) < n_steps:
        ctrl = make_controller()
        for x in inputs:
            t0 = clock()
            ctrl.step(x)
            times.append((clock() - t0) / 1e3)
            if len(times) >= n_steps:
                break
            if burst and len(times) % burst == 0:
                time.sleep(FIFO_PAUSE_S)
    return times


def linearizations(settings, inputs, limit: int):
    """(Ad, Bd, regime) of the steps that computed a gain, from one reference replay."""
    seen = []

    class Recording(AntiShuffleController):
        def _feedback_gain(self, ad, bd, regime):
            if len(seen) < limit:
                seen.append((ad.copy(), bd.copy(), regime))
            return super()._feedback_gain(ad, bd, regime)

    ctrl = Recording(settings, "alqt", backend="reference")
    for x in inputs:
        ctrl.step(x)
        if len(seen) >= limit:
            break
    return seen


def gain_times_us(settings, models) -> dict:
    """The gain alone, every method on the same linearizations."""
    c = output_matrix(settings.params)
    ws = kern.Workspace()
    prepared = [(np.ascontiguousarray(ad), np.ascontiguousarray(bd[:, 0]), bd, reg,
                 c.T @ reg.output_weight @ c, c.T @ reg.terminal_weight @ c, float(reg.input_weight[0, 0]))
                for ad, bd, reg in models]

    def each(fn) -> list[float]:
        out = []
        for item in prepared:
            out.extend(time_calls_us(lambda item=item: fn(item), 1))
        return out

    result: dict = {"riccati_fast": {}, "riccati_numpy": {}}
    for n in HORIZONS:
        result["riccati_fast"][str(n)] = percentiles(each(
            lambda it, n=n: kern.riccati_first_gain(it[0], it[1], it[4], it[5], it[6], n, ws.gain, ws.k, ws.kn,
                                                    ws.closed)))
        result["riccati_numpy"][str(n)] = percentiles(each(
            lambda it, n=n: first_move(it[0], it[2], c, it[3].output_weight, it[3].input_weight,
                                       it[3].terminal_weight, n)))
    result["scipy_dare"] = percentiles(each(lambda it: scipy_dare_gain(it[0], it[2], it[4], it[3].input_weight)))
    dlqr = dlqr_gain_or_none()
    result["dlqr"] = (percentiles(each(lambda it: dlqr(it[0], it[2], it[4], it[3].input_weight)))
                      if dlqr else None)
    return result


def fast_step_times(settings, inputs, n_steps: int, burst: int = 0) -> dict:
    out = {}
    for n in HORIZONS:
        s = dataclasses.replace(settings, horizon_steps=n)
        out[str(n)] = percentiles(step_times_us(lambda s=s: AntiShuffleController(s, "alqt", backend="fast"),
                                                inputs, n_steps, burst=burst))
    return out


def fifo_step_times(n_steps: int, priority: int = 50) -> dict:
    """fast_step_times in a child process under SCHED_FIFO ``priority`` (chrt)."""
    return fifo_child_json(f"from antishuffle.apps.bench.control_step import fifo_child; fifo_child({int(n_steps)})",
                           priority)


def run(quick: bool = False) -> dict:
    settings, scenario = _setup()
    inputs = record_paper_inputs(settings, scenario)
    n_fast = 1000 if quick else 5000
    n_ref = 100 if quick else 1000
    n_gain = 100 if quick else 500
    result: dict = {"sizes": {"control_steps": n_fast, "reference_steps": n_ref, "gain_models": n_gain},
                    "control_step_us": {}, "reference_step_us": {}, "speedup_vs_reference": {}}
    result["control_step_us"] = fast_step_times(settings, inputs, n_fast)
    for n in HORIZONS:
        s = dataclasses.replace(settings, horizon_steps=n)
        ref = percentiles(step_times_us(lambda s=s: AntiShuffleController(s, "alqt", backend="reference"), inputs,
                                        n_ref))
        result["reference_step_us"][str(n)] = ref
        result["speedup_vs_reference"][str(n)] = ratio(ref["p50"], result["control_step_us"][str(n)]["p50"])
    dare = {"scipy": percentiles(step_times_us(
        lambda: _infinite_horizon_controller(settings, "alqt", scipy_dare_gain), inputs, n_ref))}
    dlqr = dlqr_gain_or_none()
    dare["dlqr"] = (percentiles(step_times_us(lambda: _infinite_horizon_controller(settings, "alqt", dlqr),
                                              inputs, n_ref)) if dlqr else None)
    if dlqr is None:
        dare["dlqr_skipped"] = "python-control is not installed (pip install control)"
    dare["ratio_p50_vs_control_step"] = {
        peer: {str(n): ratio(dare[peer]["p50"], result["control_step_us"][str(n)]["p50"]) for n in (25, 50)}
        for peer in ("scipy", "dlqr") if dare.get(peer)}
    result["dare_step_us"] = dare
    result["gain_us"] = gain_times_us(settings, linearizations(settings, inputs, n_gain))
    g = result["gain_us"]
    result["gain_ratios_p50"] = {
        "scipy_dare_vs_riccati_fast_N25": ratio(g["scipy_dare"]["p50"], g["riccati_fast"]["25"]["p50"]),
        "riccati_numpy_vs_fast_N25": ratio(g["riccati_numpy"]["25"]["p50"], g["riccati_fast"]["25"]["p50"]),
        "dlqr_vs_riccati_fast_N25": ratio(g["dlqr"]["p50"], g["riccati_fast"]["25"]["p50"]) if g["dlqr"] else None,
    }
    result["control_step_us_fifo"] = fifo_step_times(n_fast)
    return result


def report(r: dict) -> list[str]:
    lines = ["ECU control step (alqt, paper inputs; operating point, Jacobian, ZOH, Riccati, Kalman, RLS, switch)"]
    for n in HORIZONS:
        f, ref = r["control_step_us"][str(n)], r["reference_step_us"][str(n)]
        lines.append(f"  N={n:3d}  fast: {fmt_stats(f)}   reference numpy: median {ref['p50']:.0f} us "
                     f"(x{r['speedup_vs_reference'][str(n)]:.1f})")
    fifo = r.get("control_step_us_fifo") or {}
    if "skipped" in fifo:
        lines.append(f"  under SCHED_FIFO: skipped ({fifo['skipped']})")
    else:
        for n in HORIZONS:
            lines.append(f"  N={n:3d}  fast, SCHED_FIFO 50 (bursts of {FIFO_BURST}): {fmt_stats(fifo[str(n)])}")
    d = r["dare_step_us"]
    lines.append(f"  step with scipy solve_discrete_are + gain instead: {fmt_stats(d['scipy'])}")
    lines.append("  step with python-control dlqr instead: " + (fmt_stats(d["dlqr"]) if d.get("dlqr")
                                                                 else d.get("dlqr_skipped", "n/a")))
    for peer, by_n in d["ratio_p50_vs_control_step"].items():
        lines.append(f"    {peer} step / fast step (median): " + ", ".join(f"N={n}: x{v:.1f}" for n, v in by_n.items()))
    g = r["gain_us"]
    lines.append("  gain alone (median us): fast N-step " + ", ".join(
        f"N={n} {g['riccati_fast'][str(n)]['p50']:.1f}" for n in HORIZONS) + "; numpy first_move " + ", ".join(
        f"N={n} {g['riccati_numpy'][str(n)]['p50']:.0f}" for n in HORIZONS)
        + f"; scipy DARE+gain {g['scipy_dare']['p50']:.0f}" + (f"; dlqr {g['dlqr']['p50']:.0f}" if g["dlqr"] else ""))
    return lines


def fifo_child(n_steps: int) -> None:
    """The child process of ``fifo_step_times``: its figures as JSON on stdout."""
    settings, scenario = _setup()
    print(json.dumps(fast_step_times(settings, record_paper_inputs(settings, scenario), n_steps, burst=FIFO_BURST)))


def main(argv: list[str] | None = None) -> int:
    return standalone_main(__doc__, run, report, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main))
