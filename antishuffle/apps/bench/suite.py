"""``antishuffle bench``: every benchmark, each figure next to its target, with the machine.

Runs the benchmarks of antishuffle/apps/bench/ and prints the figures with the machine they
were measured on: the ECU control step at N = 10, 25, 50, 100 (against scipy's DARE and python-control's dlqr),
RX->TX latency and period jitter over the bus (idle / loaded, normal / SCHED_FIFO), the
simulation speed (plant, one closed-loop run, a batch), peak memory, the start-up of the
command line (``antishuffle --help`` and ``antishuffle simulate --help`` against ``python -c
pass``, in the same run), the ECU's start-up after the install-time warm-up, and the
machine's own floor (wake-up latency, the cold-cache cost of a step), and last a 10-minute
soak under SCHED_FIFO for the cycles and control steps beyond 2 ms (``soak``; ``--soak-s``).

Bus figures per configuration are in ``bus.configs.<config>``: ``rx_tx_ms``, ``jitter_ms``,
``service_cycle_us`` {p50, p99, max} (the ECU's work per cycle) and ``stages_us`` (each stage
of it, docs/performance.md); the ratio of the service cycle to the control step at the
shipped horizon is ``derived.cycle_over_step.<config>``.

--quick: small sizes and no soak (CI smoke, well under 3 minutes); every key of --json is kept.
It never fails on a timing: each figure is printed next to its target as "met" or "not met",
and the exit code is 0 whatever they are.  Other jobs on the machine make figures noisy:
the load average at start and end is printed and stored with them.
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
from pathlib import Path

from antishuffle.apps.bench import bus_timing, cli_start, common, control_step, floor, sim_speed, soak_outliers, startup
from antishuffle.resources import config_file
from ecu.config import load_ecu_settings

SECTIONS = ("control", "sim", "bus", "cli", "startup", "floor", "soak")
# the bus configurations the targets name: (config, how the label says it)
_IDLE, _IDLE_FIFO, _LOAD_FIFO = ("no-load-normal", "idle, normal"), ("no-load-fifo", "idle, SCHED_FIFO"), \
    ("load-fifo", "loaded, SCHED_FIFO")
_IDLE_PINNED = ("no-load-normal-pinned", "idle, normal, ECU and plant on separate CPUs")

# (label, where in the results, comparison, target, unit); "idle": no load added by the bench
# (other jobs' load: the load average stored with each configuration)
TARGETS = (
    ("control step N=50, median", ("control_step_us", "50", "p50"), "<=", 100.0, "us"),
    ("control step N=50, p99", ("control_step_us", "50", "p99"), "<=", 300.0, "us"),
    *((f"service cycle / control step, median, {label}", ("bus", "derived", "cycle_over_step", config), "<=", 3.0,
       "x") for config, label in (_IDLE, _IDLE_FIFO, _LOAD_FIFO)),
    *((f"service cycle p99, {label}", ("bus", "configs", config, "service_cycle_us", "p99"), "<=", 200.0, "us")
      for config, label in (_IDLE, _IDLE_FIFO, _LOAD_FIFO)),
    *((f"RX->TX p99, {label}", ("bus", "configs", config, "rx_tx_ms", "p99"), "<=", 0.5, "ms")
      for config, label in (_IDLE, _IDLE_PINNED)),
    *((f"RX->TX p99, {label}", ("bus", "configs", config, "rx_tx_ms", "p99"), "<=", 0.3, "ms")
      for config, label in (_IDLE_FIFO, _LOAD_FIFO)),
    *((f"period jitter p99, {label}", ("bus", "configs", config, "jitter_ms", "p99"), "<=", 0.2, "ms")
      for config, label in (_IDLE_FIFO, _LOAD_FIFO)),
    ("plant alone", ("sim", "plant_x_realtime"), ">=", 2000.0, "x real time"),
    ("closed loop, one paper run", ("sim", "closed_loop_x_realtime"), ">=", 600.0, "x real time"),
    ("batch (2 cores)", ("sim", "batch_sim_s_per_s"), ">=", 1000.0, "sim s / s"),   # issue 13
    ("antishuffle --help start / python -c pass", ("cli", "help_ratio"), "<=", 5.0, "x"),
    ("ECU start to ready, first start after the warm-up", ("startup", "cold_s"), "<=", 2.0, "s"),
    # counted only in a soak of the target's length (soak_outliers.SOAK_S): else not measured
    ("cycles beyond 2 ms, 10-minute soak, SCHED_FIFO", ("soak", "cycles_over_limit_in_target_soak"), "<=", 0.0,
     "cycles"),
    ("control steps beyond 2 ms, 10-minute soak, SCHED_FIFO", ("soak", "steps_over_limit_in_target_soak"), "<=",
     0.0, "steps"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="small sizes (CI smoke)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write every figure as JSON")
    parser.add_argument("--only", action="append", choices=SECTIONS, default=None,
                        help="run only this section (repeatable; default: all)")
    parser.add_argument("--soak-s", type=float, default=soak_outliers.SOAK_S, metavar="S",
                        help=f"the soak section's length (default {soak_outliers.SOAK_S:.0f} s, the target's; "
                        "--quick skips the soak)")


def derived_bus_figures(results: dict) -> dict:
    """The service cycle's median over the control step's at the shipped horizon, per
    configuration: both measured in this run."""
    horizon = str(load_ecu_settings(config_file("ecu.toml")).horizon_steps)
    step = (results["control_step_us"].get(horizon) or {}).get("p50")
    return {"control_step_horizon": int(horizon), "control_step_p50_us": step,
            "cycle_over_step": {name: common.ratio((c.get("service_cycle_us") or {}).get("p50"), step)
                                for name, c in results["bus"].get("configs", {}).items()}}


def _lookup(results: dict, path: tuple[str, ...]):
    node = results
    for key in path:
        if not isinstance(node, dict) or node.get(key) is None:
            return None
        node = node[key]
    return node


def target_rows(results: dict) -> list[dict]:
    rows = []
    for label, path, op, target, unit in TARGETS:
        value = _lookup(results, path)
        met = None if value is None else (value <= target if op == "<=" else value >= target)
        rows.append({"figure": label, "measured": value, "target": f"{op} {target:g} {unit}", "met": met})
    return rows


def _format_value(value) -> str:
    if value is None:
        return "n/a"
    return f"{value:.3f}" if abs(value) < 10 else f"{value:.0f}"


def run(args: argparse.Namespace) -> int:
    mods = {"control": control_step, "sim": sim_speed, "bus": bus_timing, "cli": cli_start, "startup": startup,
            "floor": floor}
    sections = args.only or list(SECTIONS)
    t_start = time.perf_counter()
    measured_at = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    results: dict = {"machine": common.machine(), "measured_at": measured_at, "quick": bool(args.quick),
                     "sections": sections,
                     "control_step_us": None, "dare_step_us": None, "control": None,
                     "sim": {"plant_x_realtime": None, "closed_loop_x_realtime": None, "batch_sim_s_per_s": None},
                     "bus": {"rx_tx_p99_ms": None, "jitter_p99_ms": None},
                     "cli": {"help_ratio": None, "simulate_help_ratio": None},
                     "startup": {"cold_s": None, "warm_s": None}, "floor": None,
                     "soak": {"cycles_over_limit_in_target_soak": None, "steps_over_limit_in_target_soak": None},
                     "memory": {"ecu_peak_rss_mib": None, "batch_parent_peak_rss_mib": None,
                                "batch_worker_peak_rss_mib": None}}
    print("machine: " + common.describe_machine(results["machine"]), flush=True)
    if "control" in sections:
        r = mods["control"].run(args.quick)
        results["control_step_us"] = r["control_step_us"]
        results["dare_step_us"] = r["dare_step_us"]
        results["control"] = r
        print("\n".join(mods["control"].report(r)), flush=True)
    if "sim" in sections:
        r = mods["sim"].run(args.quick)
        results["sim"] = r
        results["memory"]["batch_parent_peak_rss_mib"] = r["batch"]["parent_peak_rss_mib"]
        results["memory"]["batch_worker_peak_rss_mib"] = r["batch"]["worker_peak_rss_mib"]
        print("\n".join(mods["sim"].report(r)), flush=True)
    if "bus" in sections:
        r = mods["bus"].run(args.quick)
        results["bus"] = r
        results["memory"]["ecu_peak_rss_mib"] = r.get("ecu_peak_rss_mib")
        print("\n".join(mods["bus"].report(r)), flush=True)
    for name in ("cli", "startup", "floor"):
        if name in sections:
            r = mods[name].run(args.quick)
            results[name] = r
            print("\n".join(mods[name].report(r)), flush=True)
    if "soak" in sections:   # last: ten minutes
        results["soak"] = soak_outliers.run(args.quick, args.soak_s)
        print("\n".join(soak_outliers.report(results["soak"])), flush=True)
    if "bus" in sections and results.get("control_step_us"):
        results["bus"]["derived"] = derived_bus_figures(results)
    mem = results["memory"]
    print("Memory (peak RSS): ECU process " + _format_value(mem["ecu_peak_rss_mib"]) + " MiB; largest batch worker "
          + _format_value(mem["batch_worker_peak_rss_mib"]) + " MiB (the bench process itself: "
          + _format_value(mem["batch_parent_peak_rss_mib"]) + " MiB)")
    results["targets"] = target_rows(results)
    results["load_average_end"] = common.load_average()
    results["bench_wall_s"] = time.perf_counter() - t_start
    print("\nTargets (measured on this machine, now; a timing never fails the run)")
    for row in results["targets"]:
        verdict = {True: "met", False: "NOT met", None: "not measured"}[row["met"]]
        print(f"  {row['figure']:40s} {_format_value(row['measured']):>10s}   target {row['target']:22s} {verdict}")
    print(f"load average at start {results['machine']['load_average_1_5_15']}, at end {results['load_average_end']}; "
          f"bench took {results['bench_wall_s']:.0f} s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
        print(f"figures written to {args.json}")
    return 0

