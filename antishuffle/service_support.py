"""What both service processes set up the same way: the bus, the frame log, telemetry.

A service runs as its own OS process, so its bus must reach another process: without
``--config`` it takes the shipped SocketCAN config where ``vcan0`` exists and otherwise
refuses at once, saying what to use (``service_config_path``); python-can's in-process
``virtual`` bus is there for both services in one process (``antishuffle demo``, tests).

Every resource is entered into the caller's ``contextlib.ExitStack``, so that it is closed
once, in reverse order, on every exit path (normal end, exception, SIGINT/SIGTERM).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import errno
import socket
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
from can.io.logger import MESSAGE_WRITERS

from antishuffle.bus import open_bus
from antishuffle.bus.node import NodeBus, echo_config
from antishuffle.buslog import MissingExtraError, log_suffix, log_writer, need_asammdf
from antishuffle.config.services import BusSection, TelemetrySection
from antishuffle.errors import BusConfigError, BusUnavailableError
from antishuffle.netns import udp_multicast_group_problem
from antishuffle.resources import config_file
from antishuffle.telemetry.publisher import TelemetryPublisher
from antishuffle.telemetry.session import open_session, service_config_errors
from antishuffle.telemetry.sink import NullPublisher


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--interface", choices=("virtual", "udp_multicast", "socketcan"),
                        help="override the config's bus interface")
    parser.add_argument("--channel", help="override the config's channel (vcan0, an IPv4 group, a virtual name)")
    parser.add_argument("--log", type=log_path_argument, metavar="FILE",
                        help="record every frame this process sees; format by extension (.blf .asc .log .trc .csv ...)")
    parser.add_argument("--telemetry", type=Path, metavar="JSON5",
                        help="publish telemetry over Zenoh with this session config (overrides [telemetry])")
    parser.add_argument("--no-telemetry", action="store_true", help="do not publish telemetry")


def log_path_argument(text: str) -> Path:
    """argparse ``type`` of a frame-log path: refuses, at parse time, an extension python-can
    cannot write (and ``.mf4`` without its optional ``asammdf``)."""
    path = Path(text)
    suffix = log_suffix(path)
    if suffix not in MESSAGE_WRITERS:
        raise argparse.ArgumentTypeError(
            f"{text}: no writer for '{suffix or 'no extension'}'; use one of {', '.join(sorted(MESSAGE_WRITERS))}")
    try:
        need_asammdf(path)
    except MissingExtraError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return path


def time_scale_argument(text: str) -> float:
    """argparse ``type`` of ``--time-scale``: wall seconds per simulated second, 1..1000."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 1.0 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f"{value:g}: a time scale is 1 (real time) to 1000 (1000 times slower)")
    return value


def start_time_argument(text: str) -> float:
    """argparse ``type`` of ``--start-time``: an ISO-8601 time with its zone
    (``2026-01-01T00:00:00Z``, ``2026-01-01T01:00:00+01:00``) -> Unix seconds."""
    try:
        when = datetime.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an ISO-8601 time, e.g. 2026-01-01T00:00:00Z") from None
    if when.tzinfo is None:
        raise argparse.ArgumentTypeError(f"{text!r} has no time zone: add Z (UTC) or an offset like +01:00")
    return when.timestamp()


def enter_node_bus(stack: contextlib.ExitStack, cfg: dict[str, Any], *, frame_log: can.Listener | None = None,
                   clock: Callable[[], float] | None = None) -> NodeBus:
    """The node's bus (``antishuffle.bus.node``): opened so that the node's own frames echo
    back where the interface can (their receive stamps are the sent frames' stamps in
    ``frame_log``), echoes never handed to the service, every frame logged once; on exit
    the last echoes are read before the bus is shut down. Enter ``frame_log`` first: it is
    closed after this bus."""
    opened, echoes = echo_config(cfg, logging=frame_log is not None and clock is None)
    bus = enter_bus(stack, opened)
    node = NodeBus(bus, echoes=echoes, frame_log=frame_log, clock=clock,
                   serialize_sends=cfg.get("interface") == "virtual")
    stack.callback(node.flush)
    return node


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
    elif (problem := udp_multicast_group_problem(cfg["channel"])) is not None:  # only --channel can get here
        raise BusConfigError(f"--channel {problem}")
    return cfg


VCAN_CHANNEL = "vcan0"
_CONFIG_OF_INTERFACE = {"socketcan": "socketcan", "udp_multicast": "udp", "virtual": "virtual"}
# what reaches another process, for the hints (README "Two processes on a bus")
TWO_PROCESS_HINT = ("use SocketCAN vcan0 (sudo docker/setup-vcan.sh, then --interface socketcan), or "
                    "udp_multicast with both processes inside one scripts/in-private-netns shell "
                    "(--interface udp_multicast), or `antishuffle demo` for both in one process")


def has_network_interface(name: str) -> bool:
    """Whether this network namespace has the interface ``name`` (e.g. ``vcan0``)."""
    return name in (n for _, n in socket.if_nameindex())


def service_config_path(service: str, args: argparse.Namespace) -> Path:
    """The service config of ``service`` (``ecu`` or ``plant``): ``--config``; else the
    shipped one of ``--interface``; else the SocketCAN one where ``vcan0`` exists; else a
    ``BusUnavailableError``: the in-process ``virtual`` bus would never meet the other service."""
    if args.config is not None:
        return args.config
    if args.interface:
        return config_file("services", f"{service}-{_CONFIG_OF_INTERFACE[args.interface]}.toml")
    if has_network_interface(VCAN_CHANNEL):
        return config_file("services", f"{service}-socketcan.toml")
    raise BusUnavailableError(f"{service}: no --config, and this machine has no {VCAN_CHANNEL}; python-can's "
                              f"'virtual' bus reaches only this process, never the other service: "
                              f"{TWO_PROCESS_HINT}")


def warn_if_alone(service: str, cfg: dict[str, Any]) -> None:
    """One line on stderr when ``cfg`` is the in-process ``virtual`` bus: fine for both
    services in one process, but nothing in another process will ever answer."""
    if cfg["interface"] == "virtual":
        print(f"{service}: on python-can's in-process 'virtual' bus '{cfg['channel']}': only this process "
              f"is on it (two processes: {TWO_PROCESS_HINT})", file=sys.stderr, flush=True)


def enter_bus(stack: contextlib.ExitStack, cfg: dict[str, Any]) -> can.BusABC:
    """Open the bus ``cfg`` describes, shut down on exit; a bus this machine cannot open is
    a ``BusUnavailableError`` that says what to do."""
    try:
        bus = open_bus(cfg)
    except OSError as exc:
        if cfg["interface"] != "socketcan":
            raise
        if exc.errno == errno.EAFNOSUPPORT:
            fix = "this kernel has no SocketCAN"
        elif exc.errno == errno.ENODEV:
            fix = f"no such device: create it (sudo docker/setup-vcan.sh for {VCAN_CHANNEL})"
        else:
            fix = exc.strerror or str(exc)
        raise BusUnavailableError(f"cannot open socketcan {cfg['channel']}: {fix}; otherwise "
                                  f"udp_multicast inside scripts/in-private-netns (--interface udp_multicast), "
                                  f"or `antishuffle demo` in one process") from None
    stack.callback(bus.shutdown)
    return bus


class DeferredFrameLog(can.Listener):
    """A frame log whose writes wait for ``flush()``: a 20 ms task queues each frame (one
    list append) and writes the queue after its command frame is sent, so that a writer's
    occasional slow call (BLF compresses 128 KiB blocks: milliseconds) never delays an
    answer.  At most ``max_pending`` frames wait (a babbling bus): beyond, they are written
    at once.  ``stop()`` writes what is queued and stops the writer."""

    def __init__(self, writer: can.Listener, max_pending: int = 1024) -> None:
        self._writer = writer
        self._pending: list[can.Message] = []
        self._max_pending = max_pending

    def on_message_received(self, msg: can.Message) -> None:
        self._pending.append(msg)
        if len(self._pending) >= self._max_pending:
            self.flush()

    def flush(self) -> None:
        if self._pending:
            write = self._writer.on_message_received
            for msg in self._pending:
                write(msg)
            self._pending.clear()

    def stop(self) -> None:
        self.flush()
        self._writer.stop()


def enter_frame_log(stack: contextlib.ExitStack, path: Path | None, *,
                    deferred: bool = False) -> can.Listener | None:
    """A python-can writer chosen by the file's extension (an .mf4 with the DBC attached),
    stopped (flushed, closed) on exit; with ``deferred`` wrapped in a ``DeferredFrameLog``
    (the caller calls its ``flush()``)."""
    if path is None:
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = log_writer(path)
    if deferred:
        writer = DeferredFrameLog(writer)
    stack.callback(writer.stop)
    return writer


def enter_telemetry(stack: contextlib.ExitStack, section: TelemetrySection, base: Path,
                    args: argparse.Namespace):
    """A Zenoh publisher, or a publisher that drops everything when telemetry is off; a
    session that cannot open (a taken port, a bad file) is a ``ConfigError`` of its file."""
    if getattr(args, "no_telemetry", False):
        return NullPublisher()
    path = getattr(args, "telemetry", None) or (section.config_path(base) if section.enabled else None)
    if path is None:
        return NullPublisher()
    with service_config_errors(Path(path), "telemetry"):
        session = open_session(path)
    stack.callback(session.close)
    publisher = TelemetryPublisher(session)
    stack.callback(publisher.close)
    return publisher
