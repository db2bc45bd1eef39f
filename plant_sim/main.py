"""``python -m plant_sim``: run the plant simulator on a bus.

The plant knows the bus contract only: it runs on the DBC's cycle time and records the
ECU's weight set as ``ASC_Status`` reports it.  ``antishuffle plant`` runs the same and then
prints the run's metrics (they need the ECU's Table I, which the plant does not know).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
from dataclasses import dataclass
from pathlib import Path

from antishuffle.faults import parse_fault
from antishuffle.kernel_cache import use_cached_kernels
from antishuffle.physics import _kernels as physics_kernels
from antishuffle.bus.node import LockstepClock, start_epoch
from antishuffle.service_support import (add_bus_arguments, bus_mapping, enter_bus, enter_frame_log, enter_node_bus,
                                         enter_telemetry, service_config_path, start_time_argument,
                                         time_scale_argument, warn_if_alone)
from antishuffle.runtime import apply_cpu_affinity
from antishuffle.shutdown import stop_on_signals
from plant_sim.scenario import Scenario, load_scenario
from plant_sim.sensors import seed_argument
from plant_sim.service import PlantService
from plant_sim.service_config import load_plant_service_config, scenario_source
from plant_sim.trace import Trace


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None,
                        help="service config (default: config/services/plant-<interface>.toml for --interface; "
                             "without either, plant-socketcan.toml where vcan0 exists, else an error saying what "
                             "to use)")
    parser.add_argument("--scenario", help="scenario name or path (overrides the config)")
    parser.add_argument("--pacing", choices=("realtime", "lockstep"), help="override [pacing] mode")
    parser.add_argument("--seed", type=seed_argument, default=None)
    parser.add_argument("--no-noise", action="store_true")
    parser.add_argument("--stats-json", type=Path, metavar="FILE", help="write bus statistics on exit")
    parser.add_argument("--loops", type=int, default=1,
                        help="run the scenario this many times with the state carried over (e.g. the "
                             "loopable 'soak' scenario); no trace (and no metrics) then")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND:MESSAGE[:PARAM][@START-END]",
                        help="inject a fault into the frames this plant sends (repeatable), e.g. "
                             "drop:ESC_WheelSpeedRear@3.5-5")
    parser.add_argument("--time-scale", type=time_scale_argument, metavar="K",
                        help="realtime: run K times slower than real time (override [pacing] time_scale; the ECU "
                             "needs the same --time-scale)")
    parser.add_argument("--start-time", type=start_time_argument, metavar="ISO-8601",
                        help="lockstep: the date of the log's first frame, e.g. 2026-01-01T00:00:00Z "
                             "(default: when the run starts); its frames carry this plus simulated time")
    add_bus_arguments(parser)


@dataclass
class PlantRun:
    scenario: Scenario
    trace: Trace | None      # None for a looping run
    stats: dict              # PlantRunStats.summary()
    complete: bool           # every period of every loop ran


def run_plant(args: argparse.Namespace) -> PlantRun:
    """Run the plant service as ``args`` say; write ``--stats-json``."""
    path = service_config_path("plant", args)
    cfg = load_plant_service_config(path)
    scenario = load_scenario(args.scenario or scenario_source(path, cfg))
    pacing = cfg.pacing if not args.pacing else cfg.pacing.model_copy(update={"mode": args.pacing})
    if args.time_scale is not None:
        pacing = pacing.model_copy(update={"time_scale": args.time_scale})
    if args.start_time is not None and pacing.mode != "lockstep":
        raise SystemExit("error: --start-time dates a lockstep log; a realtime log carries the wall clock")
    print(use_cached_kernels([physics_kernels], "plant"), flush=True)   # never compile at start-up
    with stop_on_signals() as stop, contextlib.ExitStack() as stack:
        bus_cfg = bus_mapping(cfg.bus, args)
        warn_if_alone("plant", bus_cfg)
        frame_log = enter_frame_log(stack, args.log, deferred=True)   # written after each period's frames
        # lockstep: the start epoch plus simulated time; realtime: the wire's stamps
        clock = LockstepClock(args.start_time or start_epoch()) if pacing.mode == "lockstep" else None
        bus = enter_node_bus(stack, bus_cfg, frame_log=frame_log, clock=clock)
        faults = [parse_fault(text) for text in args.fault]
        intruder = enter_bus(stack, bus_cfg) if any(f.kind == "foreign" for f in faults) else None
        telemetry = enter_telemetry(stack, cfg.telemetry, path.parent, args)
        service = PlantService(scenario=scenario, pacing=pacing, actuator=cfg.actuator, bus=bus,
                               telemetry=telemetry, seed=args.seed,
                               noise=False if args.no_noise else None, frame_log=frame_log, log_clock=clock,
                               faults=faults, intruder=intruder, record=args.loops == 1)
        print(f"plant: scenario {scenario.name} on {bus_cfg['interface']}:{bus_cfg['channel']}, {pacing.mode}"
              f"{f', {args.loops} loops' if args.loops > 1 else ''}", flush=True)
        # Start-up made many long-lived objects: move them out of the collector's way, so
        # that a full collection in the loop costs ~0 instead of ~60 ms (a deadline miss).
        gc.collect()
        gc.freeze()
        print(apply_cpu_affinity(pacing.cpu_affinity), flush=True)
        trace = service.run(stop, loops=args.loops)
    stats = service.stats.summary()
    if args.stats_json:
        args.stats_json.parent.mkdir(parents=True, exist_ok=True)
        args.stats_json.write_text(json.dumps(stats, indent=2) + "\n")
    return PlantRun(scenario=scenario, trace=trace, stats=stats,
                    complete=stats["cycles"] == args.loops * service.n_periods)


def print_summary(run: PlantRun) -> None:
    s = run.stats
    print(f"plant: {s['cycles']} cycles, {s['answered']} answered ({s['answered_late']} late), {s['unanswered']} "
          f"unanswered, {s['fallback_cycles']} on demand torque alone", flush=True)


def run(args: argparse.Namespace) -> int:
    result = run_plant(args)
    print_summary(result)
    return 0 if result.complete else 1
