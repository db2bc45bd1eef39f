"""``antishuffle ecu`` / ``python -m ecu``: run the ECU process on a bus."""

from __future__ import annotations

import argparse
import gc
import contextlib
import json
import sys
from pathlib import Path

from antishuffle.faults import parse_fault
from antishuffle.kernel_cache import compiled_signatures, use_cached_kernels
from antishuffle.physics import _kernels as physics_kernels
from antishuffle.runtime import apply_cpu_affinity
from antishuffle.service_support import (add_bus_arguments, bus_mapping, enter_frame_log, enter_node_bus,
                                         enter_telemetry, service_config_path, time_scale_argument, warn_if_alone)
from antishuffle.shutdown import stop_on_signals
from ecu import _kernels as ecu_kernels
from ecu.calibration.exchange import CalibrationExchange
from ecu.calibration.parameter_set import CalibrationSet
from ecu.calibration.service import enter_calibration
from ecu.config import load_ecu_settings
from ecu.controller import available_modes
from ecu.realtime import apply_realtime_priority
from ecu.service import EcuService
from ecu.service_config import ecu_config_file, load_ecu_service_config
from ecu.xcp_binding import XcpTelemetrySink, enter_xcp


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None,
                        help="service config (default: config/services/ecu-<interface>.toml for --interface; "
                             "without either, ecu-socketcan.toml where vcan0 exists, else an error saying what "
                             "to use)")
    parser.add_argument("--controller", help="none, flqt-<regime>, alqt (overrides the config)")
    parser.add_argument("--ecu-config", type=Path, default=None,
                        help="controller tuning, e.g. config/tuned/ecu.toml (overrides the config's ecu_config)")
    parser.add_argument("--time-base", choices=("monotonic", "frames"), help="override [task] time_base")
    parser.add_argument("--time-scale", type=time_scale_argument, metavar="K",
                        help="override [task] time_scale: run K times slower than real time (an emulated target)")
    parser.add_argument("--listen-only", action="store_true",
                        help="shadow mode: compute and publish, transmit nothing")
    parser.add_argument("--max-cycles", type=int, default=None, help="stop after this many cycles")
    parser.add_argument("--stats-json", type=Path, metavar="FILE", help="write cycle statistics on exit")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND:MESSAGE[:PARAM][@START-END]",
                        help="inject a fault into the frames this ECU sends (repeatable; times in s since "
                             "start), e.g. drop:ASC_TorqueComp@2-3")
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    path = service_config_path("ecu", args)
    cfg = load_ecu_service_config(path)
    settings = load_ecu_settings(args.ecu_config or ecu_config_file(path, cfg))
    mode = args.controller or cfg.controller
    if mode not in available_modes(settings):
        print(f"error: unknown controller '{mode}' (known: {', '.join(available_modes(settings))})", file=sys.stderr)
        return 2
    task = cfg.task if not args.time_base else cfg.task.model_copy(update={"time_base": args.time_base})
    if args.time_scale is not None:
        task = task.model_copy(update={"time_scale": args.time_scale})
    # Never compile at start-up: the kernels come from the warm-up's cache, or the
    # readable backend runs (and says so).
    print(use_cached_kernels([ecu_kernels, physics_kernels], "ecu"), flush=True)
    with stop_on_signals() as stop, contextlib.ExitStack() as stack:
        bus_cfg = bus_mapping(cfg.bus, args)
        warn_if_alone("ecu", bus_cfg)
        frame_log = enter_frame_log(stack, args.log, deferred=True)   # written after each cycle
        bus = enter_node_bus(stack, bus_cfg, frame_log=frame_log)  # every frame once, one clock
        faults = [parse_fault(text) for text in args.fault]
        telemetry = enter_telemetry(stack, cfg.telemetry, path.parent, args)
        calibration = None
        if cfg.calibration.enabled:
            calibration = enter_calibration(stack, cfg.calibration, path.parent, settings,
                                            other_writers=cfg.xcp.enabled and cfg.xcp.writes)
            print(f"ecu: {calibration.banner}", flush=True)
        exchange = calibration.exchange if calibration is not None else None
        if cfg.xcp.enabled:  # XCP writes take the same exchange (one validation, one change log)
            if exchange is None:
                exchange = CalibrationExchange(CalibrationSet.from_settings(settings), writes_enabled=cfg.xcp.writes)
            xcp = enter_xcp(stack, cfg.xcp, path, exchange, bus_cfg)
            telemetry = XcpTelemetrySink(telemetry, xcp)   # DAQ: the 20 ms cycle's telemetry fields
            print(f"ecu: {xcp.banner}", flush=True)
        service = EcuService(settings=settings, task=task, mode=mode, bus=bus, telemetry=telemetry,
                             listen_only=args.listen_only, frame_log=frame_log,
                             plausibility=cfg.plausibility.limits(), faults=faults, calibration=exchange)
        # Real-time priority only now: building the service (loading the compiled kernels,
        # opening Zenoh) is start-up work, not the 20 ms task's.
        print(apply_realtime_priority(task.realtime_priority), flush=True)
        print(apply_cpu_affinity(task.cpu_affinity), flush=True)
        # Start-up made many long-lived objects: move them out of the collector's way, so
        # that a full collection in the loop costs ~0 instead of ~60 ms (a deadline miss).
        gc.collect()
        gc.freeze()
        print(f"ecu: controller {mode} on {bus_cfg['interface']}:{bus_cfg['channel']}, trigger {task.trigger}, "
              f"time base {task.time_base}{', listen-only' if args.listen_only else ''}; ready", flush=True)
        compiled_before = compiled_signatures([ecu_kernels, physics_kernels])
        stats = service.run(stop, max_cycles=args.max_cycles)
    summary = stats.summary()
    summary["kernels_compiled_in_loop"] = compiled_signatures([ecu_kernels, physics_kernels]) - compiled_before
    print(f"ecu: stopped after {summary['cycles']} cycles ({summary['overruns']} overruns)", flush=True)
    if args.stats_json:
        args.stats_json.parent.mkdir(parents=True, exist_ok=True)
        args.stats_json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0
