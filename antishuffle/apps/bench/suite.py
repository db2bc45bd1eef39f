"""``antishuffle bench``: every benchmark, each figure next to its target, with the machine.

Runs the benchmarks of antishuffle/apps/bench/ and prints the figures with the machine they
were measured on: the ECU control step at N = 10, 25, 50, 100 (against scipy's DARE and python-control's dlqr),
RX->TX latency and period jitter over the bus (idle / loaded, normal / SCHED_FIFO), the
simulation speed (plant, one closed-loop run, a batch), peak memory, and the start-up of the
command line (``antishuffle --help`` and ``antishuffle simulate --help`` against ``python -c
pass``, in the same run).

--quick: small sizes (CI smoke, well under 3 minutes); every key of --json is kept.
It never fails on a timing: each figure is printed next to its target as "met" or "not met",
and the exit code is 0 whatever they are.  Other jobs on the machine make figures noisy:
the load average at start and end is printed and stored with them.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from antishuffle.apps.bench import bus_timing, cli_start, common, control_step, sim_speed

SECTIONS = ("control", "sim", "bus", "cli")

# (label, where in the results, comparison, target, unit)
TARGETS = (
    ("control step N=50, median", ("control_step_us", "50", "p50"), "<=", 100.0, "us"),
    ("control step N=50, p99", ("control_step_us", "50", "p99"), "<=", 300.0, "us"),
    ("RX->TX p99, no load added", ("bus", "rx_tx_p99_ms"), "<=", 1.0, "ms"),
    ("RX->TX p99, load + SCHED_FIFO", ("bus", "rx_tx_p99_ms_load_fifo"), "<=", 1.0, "ms"),
    ("period jitter p99, no load added", ("bus", "jitter_p99_ms"), "<=", 1.0, "ms"),
    ("period jitter p99, load + SCHED_FIFO", ("bus", "jitter_p99_ms_load_fifo"), "<=", 0.3, "ms"),
    ("plant alone", ("sim", "plant_x_realtime"), ">=", 1000.0, "x real time"),
    ("closed loop, one paper run", ("sim", "closed_loop_x_realtime"), ">=", 100.0, "x real time"),
    ("batch (2 cores)", ("sim", "batch_sim_s_per_s"), ">=", 300.0, "sim s / s"),
    ("antishuffle --help start / python -c pass", ("cli", "help_ratio"), "<=", 5.0, "x"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="small sizes (CI smoke)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write every figure as JSON")
    parser.add_argument("--only", action="append", choices=SECTIONS, default=None,
                        help="run only this section (repeatable; default: all)")
    parser.add_argument("--no-start-up", action="store_true",
                        help="skip the ECU start-up measurement (two fresh processes, one compiling)")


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
    mods = {"control": control_step, "sim": sim_speed, "bus": bus_timing, "cli": cli_start}
    sections = args.only or list(SECTIONS)
    t_start = time.perf_counter()
    results: dict = {"machine": common.machine(), "quick": bool(args.quick), "sections": sections,
                     "control_step_us": None, "dare_step_us": None, "control": None,
                     "sim": {"plant_x_realtime": None, "closed_loop_x_realtime": None, "batch_sim_s_per_s": None},
                     "bus": {"rx_tx_p99_ms": None, "jitter_p99_ms": None},
                     "cli": {"help_ratio": None, "simulate_help_ratio": None},
                     "memory": {"ecu_peak_rss_mib": None, "batch_parent_peak_rss_mib": None,
                                "batch_worker_peak_rss_mib": None}}
    print("machine: " + common.describe_machine(results["machine"]), flush=True)
    if "control" in sections:
        r = mods["control"].run(args.quick, startup=not args.no_start_up)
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
    if "cli" in sections:
        r = mods["cli"].run(args.quick)
        results["cli"] = r
        print("\n".join(mods["cli"].report(r)), flush=True)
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
