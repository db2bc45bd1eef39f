"""What both service processes set up the same way: the bus, the frame log, telemetry.

Every resource is entered into the caller's ``contextlib.ExitStack``, so that it is closed
once, in reverse order, on every exit path (normal end, exception, SIGINT/SIGTERM).
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

import can

from antishuffle.bus import open_bus
from antishuffle.config.services import BusSection, TelemetrySection


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--interface", choices=("virtual", "udp_multicast", "socketcan"),
                        help="override the config's bus interface")
    parser.add_argument("--channel", help="override the config's channel (vcan0, an IPv4 group, a virtual name)")
    parser.add_argument("--log", type=Path, metavar="FILE",
                        help="record every frame this process sees; format by extension (.blf .asc .log .trc .csv ...)")
    parser.add_argument("--telemetry", type=Path, metavar="JSON5",
                        help="publish telemetry over Zenoh with this session config (overrides [telemetry])")
    parser.add_argument("--no-telemetry", action="store_true", help="do not publish telemetry")


def bus_mapping(section: BusSection, args: argparse.Namespace) -> dict[str, Any]:
    cfg = section.as_mapping()
    if getattr(args, "interface", None):
        cfg["interface"] = args.interface
        if args.interface != section.interface and not getattr(args, "channel", None):
            cfg["channel"] = {"socketcan": "vcan0", "udp_multicast": "239.74.163.2",
                              "virtual": section.channel}[args.interface]
    if getattr(args, "channel", None):
        cfg["channel"] = args.channel
    if cfg["interface"] != "udp_multicast":
        cfg.pop("port", None)
    return cfg


def enter_bus(stack: contextlib.ExitStack, cfg: dict[str, Any]) -> can.BusABC:
    bus = open_bus(cfg)
    stack.callback(bus.shutdown)
    return bus


def enter_frame_log(stack: contextlib.ExitStack, path: Path | None) -> can.Listener | None:
    """A python-can writer chosen by the file's extension, stopped (flushed, closed) on exit."""
    if path is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = can.Logger(str(path))
    stack.callback(writer.stop)
    return writer


def enter_telemetry(stack: contextlib.ExitStack, section: TelemetrySection, base: Path,
                    args: argparse.Namespace):
    """A Zenoh publisher, or a publisher that drops everything when telemetry is off."""
    from antishuffle.telemetry.publisher import NullPublisher

    if getattr(args, "no_telemetry", False):
        return NullPublisher()
    path = getattr(args, "telemetry", None) or (section.config_path(base) if section.enabled else None)
    if path is None:
        return NullPublisher()
    from antishuffle.telemetry.publisher import TelemetryPublisher
    from antishuffle.telemetry.session import open_session

    session = open_session(path)
    stack.callback(session.close)
    publisher = TelemetryPublisher(session)
    stack.callback(publisher.close)
    return publisher
