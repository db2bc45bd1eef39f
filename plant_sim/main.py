"""``antishuffle plant`` / ``python -m plant_sim``: run the plant simulator on a bus."""

from __future__ import annotations

import argparse
import gc
import contextlib
import json
from pathlib import Path

from antishuffle.apps.closed_loop import regime_names_of
from antishuffle.faults import parse_fault
from antishuffle.apps.metrics import compute_metrics
from antishuffle.apps.report import format_table, run_result, write_json
from antishuffle.resources import config_file
from antishuffle.service_support import (add_bus_arguments, bus_mapping, enter_bus, enter_frame_log, enter_telemetry,
                                         node_bus)
from antishuffle.shutdown import stop_on_signals
from ecu.config import load_ecu_settings
from plant_sim.scenario import load_scenario
from plant_sim.service import PlantService
from plant_sim.service_config import load_plant_service_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None,
                        help="service config (default: config/services/plant-virtual.toml)")
    parser.add_argument("--scenario", help="scenario name or path (overrides the config)")
    parser.add_argument("--pacing", choices=("realtime", "lockstep"), help="override [pacing] mode")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--no-noise", action="store_true")
    parser.add_argument("--label", default="bus", help="controller name written into the metrics JSON")
    parser.add_argument("--ecu-config", type=Path, default=None,
                        help="the ECU's Table I rows, for switch_ok (default: config/ecu.toml)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the metrics JSON (schema of simulate --json)")
    parser.add_argument("--stats-json", type=Path, metavar="FILE", help="write bus statistics on exit")
    parser.add_argument("--loops", type=int, default=1,
                        help="run the scenario this many times with the state carried over (e.g. the "
                             "loopable 'soak' scenario); no metrics are computed then")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND:MESSAGE[:PARAM][@START-END]",
                        help="inject a fault into the frames this plant sends (repeatable), e.g. "
                             "drop:ESC_WheelSpeedRear@3.5-5")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    path = args.config or config_file("services", "plant-virtual.toml")
    cfg = load_plant_service_config(path)
    scenario = load_scenario(args.scenario or cfg.scenario)
    settings = load_ecu_settings(args.ecu_config or config_file("ecu.toml"))
    pacing = cfg.pacing if not args.pacing else cfg.pacing.model_copy(update={"mode": args.pacing})
    with stop_on_signals() as stop, contextlib.ExitStack() as stack:
        bus_cfg = bus_mapping(cfg.bus, args)
        bus = node_bus(enter_bus(stack, bus_cfg), bus_cfg)  # drop udp echoes: each frame logged once
        frame_log = enter_frame_log(stack, args.log)
        faults = [parse_fault(text) for text in args.fault]
        intruder = enter_bus(stack, bus_cfg) if any(f.kind == "foreign" for f in faults) else None
        telemetry = enter_telemetry(stack, cfg.telemetry, path.parent, args)
        service = PlantService(scenario=scenario, pacing=pacing, actuator=cfg.actuator, bus=bus,
                               telemetry=telemetry, regime_names=regime_names_of(settings),
                               period_s=settings.period_s, seed=args.seed,
                               noise=False if args.no_noise else None, frame_log=frame_log,
                               faults=faults, intruder=intruder, record=args.loops == 1)
        print(f"plant: scenario {scenario.name} on {bus_cfg['interface']}:{bus_cfg['channel']}, {pacing.mode}"
              f"{f', {args.loops} loops' if args.loops > 1 else ''}", flush=True)
        # Start-up made many long-lived objects: move them out of the collector's way, so
        # that a full collection in the loop costs ~0 instead of ~60 ms (a deadline miss).
        gc.collect()
        gc.freeze()
        trace = service.run(stop, loops=args.loops)
    result = None
    if trace is not None:
        result = run_result(args.label, scenario.name, compute_metrics(trace, settings.regimes))
        print(format_table([result]))
    stats = service.stats.summary()
    print(f"plant: {stats['cycles']} cycles, {stats['answered']} answered ({stats['answered_late']} late), {stats['unanswered']} unanswered, "
          f"{stats['fallback_cycles']} on demand torque alone", flush=True)
    if args.json and result is not None:
        write_json(args.json, result)
    if args.stats_json:
        args.stats_json.parent.mkdir(parents=True, exist_ok=True)
        args.stats_json.write_text(json.dumps(stats, indent=2) + "\n")
    return 0 if stats["cycles"] == args.loops * round(scenario.duration_s / settings.period_s) else 1
