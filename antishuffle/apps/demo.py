"""``antishuffle demo``: both services over a CAN bus, the paper scenario for every controller.

Default: python-can's in-process ``virtual`` bus, lockstep pacing, one process: needs no
kernel module and no network.  Writes per controller the bus log, the metrics and the figures.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from antishuffle.apps.bus_loop import run_over_bus
from antishuffle.faults import FaultSpec, explains_missing_answer, parse_fault
from antishuffle.apps.metrics import compute_metrics, run_notes
from antishuffle.apps.report import bus_run_note, coverage_lines, format_table, run_result, write_json
from antishuffle.resources import config_file
from antishuffle.service_support import start_time_argument
from antishuffle.apps.simulate import write_figures
from ecu.config import load_ecu_settings
from ecu.controller import available_modes
from plant_sim.scenario import load_scenario
from plant_sim.service import PlantRunStats
from plant_sim.sensors import seed_argument

DEFAULT_CHANNELS = {"virtual": "antishuffle-demo", "udp_multicast": "239.74.163.2", "socketcan": "vcan0"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("demo-out"), help="output directory (default: ./demo-out)")
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--controller", default="all", help="none, flqt-<regime>, alqt or all (default: all)")
    parser.add_argument("--interface", choices=tuple(DEFAULT_CHANNELS), default="virtual",
                        help="bus: virtual (default, in-process), udp_multicast (only in a loopback-only "
                             "network namespace), socketcan")
    parser.add_argument("--channel", default=None, help="bus channel (default per interface)")
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--ecu-config", type=Path, default=None,
                        help="ECU config, e.g. config/tuned/ecu.toml (default: config/ecu.toml, Table I)")
    parser.add_argument("--seed", type=seed_argument, default=None)
    parser.add_argument("--no-noise", action="store_true")
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND:MESSAGE[:PARAM][@START-END]",
                        help="inject a fault at the node that sends MESSAGE (by the DBC: ASC_* at the ECU, EMS_* and "
                             "ESC_* at the plant; silence:* at both; babble and foreign from a third node); "
                             "repeatable, scenario seconds; e.g. drop:ESC_WheelSpeedRear@3.5-5, "
                             "stuck:ASC_TorqueComp@2-3")
    parser.add_argument("--start-time", type=start_time_argument, metavar="ISO-8601",
                        help="lockstep: the date of each log's first frame, e.g. 2026-01-01T00:00:00Z for a "
                             "reproducible log (default: when the run starts)")


def _answers_ok(plant: PlantRunStats, faults: list[FaultSpec], period_s: float) -> bool:
    """Every period answered, or each unanswered one explained by an injected fault on the
    answer's path (said on stdout); an unexplained one fails the run."""
    if plant.unanswered == 0:
        return True
    explained = [t for t in plant.unanswered_at_s if any(explains_missing_answer(f, t, period_s) for f in faults)]
    unexplained = plant.unanswered - len(explained)
    print(f"  {plant.unanswered} periods unanswered: {len(explained)} while an injected fault took the trigger or "
          f"the answer, {unexplained} without one", flush=True)
    return unexplained == 0


def run(args: argparse.Namespace) -> int:
    settings = load_ecu_settings(args.ecu_config or config_file("ecu.toml"))
    scenario = load_scenario(args.scenario)
    modes = available_modes(settings)
    controllers = modes if args.controller == "all" else [args.controller]
    if any(c not in modes for c in controllers):
        print(f"error: unknown controller '{args.controller}' (known: {', '.join(modes)}, all)", file=sys.stderr)
        return 2
    if args.start_time is not None and args.pacing != "lockstep":
        print("error: --start-time dates a lockstep log; a realtime log carries the wall clock", file=sys.stderr)
        return 2
    bus_cfg = {"interface": args.interface, "channel": args.channel or DEFAULT_CHANNELS[args.interface]}
    args.out.mkdir(parents=True, exist_ok=True)
    runs, results, ok = [], [], True
    faults = [parse_fault(text) for text in args.fault]
    for controller in controllers:
        log_path = args.out / f"bus-{controller}.blf"
        with tqdm(total=scenario.duration_s, desc=f"{controller} over {args.interface}", unit="sim-s",
                  file=sys.stderr, leave=False, bar_format="{desc}: {percentage:3.0f}% |{bar}| {n:.1f}/{total:.1f} sim-s",
                  disable=None) as bar:
            run = run_over_bus(scenario, settings, controller, bus_cfg, pacing=args.pacing, log_path=log_path,
                               seed=args.seed, noise=False if args.no_noise else None, faults=faults,
                               progress=lambda t: bar.update(t - bar.n), start_time_s=args.start_time)
        result = run_result(controller, scenario.name, compute_metrics(run.trace, settings.regimes))
        write_json(args.out / f"metrics-{controller}.json", result)
        lat = run.ecu.summary()["rx_tx_latency_us"]
        print(f"{controller}: {run.plant.cycles} cycles, {run.plant.answered} answered, "
              f"{run.plant.fallback_cycles} on demand alone; ECU RX->TX p50 {lat['p50']:.0f} us, "
              f"p99 {lat['p99']:.0f} us; log {log_path}", flush=True)
        ok &= _answers_ok(run.plant, faults, settings.period_s)
        runs.append((run.trace, result))
        results.append(result)
    print(f"scenario {scenario.name} over the bus ({args.interface}, {args.pacing}): {scenario.description}")
    print(format_table(results, note=bus_run_note(settings.period_s)))
    notes = {trace.controller: run_notes(trace, scenario.params, scenario.plant_step_s) for trace, _ in runs}
    for line in coverage_lines({controller: lines for controller, (lines, _) in notes.items()}):
        print(line)
    ok &= all(trusted for _, trusted in notes.values())
    if not args.no_plots:
        for path in write_figures(runs, scenario, settings, args.out):
            print(f"figure {path}")
    return 0 if ok else 1
