"""What both service processes set up the same way: the bus, the frame log, telemetry.

Every resource is entered into the caller's ``contextlib.ExitStack``, so that it is closed
once, in reverse order, on every exit path (normal end, exception, SIGINT/SIGTERM).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import time
from pathlib import Path
from typing import Any

import can
from can.io.logger import MESSAGE_WRITERS

from antishuffle.bus import open_bus
from antishuffle.buslog import MissingExtraError, log_writer, need_asammdf
from antishuffle.config.services import BusSection, TelemetrySection
from antishuffle.telemetry.publisher import TelemetryPublisher
from antishuffle.telemetry.session import open_session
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
    suffixes = [s.lower() for s in path.suffixes]
    suffix = suffixes[-2] if len(suffixes) >= 2 and suffixes[-1] == ".gz" else path.suffix.lower()
    if suffix not in MESSAGE_WRITERS:
        raise argparse.ArgumentTypeError(
            f"{text}: no writer for '{suffix or 'no extension'}'; use one of {', '.join(sorted(MESSAGE_WRITERS))}")
    try:
        need_asammdf(path)
    except MissingExtraError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return path


class NodeBus:
    """The bus as one node sees it, for its frame log.

    A CAN controller sees the frames it sends: with ``frame_log`` each frame this node
    sends is logged once it is sent (``is_rx`` False, stamped with the wall clock like
    python-can's receive timestamps). ``udp_multicast`` delivers a sender's own frames back
    to it: with ``drop_echo`` a received frame equal (id and data) to one of the last
    ``ECHO_WINDOW`` frames this node sent is taken as that frame's echo and dropped, so a
    log holds each frame once; a frame of another sender, even with one of this node's
    ids, is kept. Everything else is the wrapped bus's.
    """

    ECHO_WINDOW = 64

    def __init__(self, bus: can.BusABC, *, drop_echo: bool, frame_log: can.Listener | None = None) -> None:
        self._bus = bus
        self._drop_echo = drop_echo
        self._frame_log = frame_log
        self._unechoed: collections.deque[tuple[int, bytes]] = collections.deque()
        # ids in the window: another node's frame (every received input) is told apart
        # without comparing it against the whole window
        self._unechoed_ids: collections.Counter[int] = collections.Counter()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout=timeout)
        if self._drop_echo:
            if len(self._unechoed) >= self.ECHO_WINDOW:
                self._forget(self._unechoed.popleft())
            self._unechoed.append((msg.arbitration_id, bytes(msg.data)))
            self._unechoed_ids[msg.arbitration_id] += 1
        if self._frame_log is not None:
            msg.timestamp = time.time()
            msg.is_rx = False
            self._frame_log.on_message_received(msg)

    def _forget(self, key: tuple[int, bytes]) -> None:
        ids = self._unechoed_ids
        ids[key[0]] -= 1
        if not ids[key[0]]:
            del ids[key[0]]

    def _is_echo(self, msg: can.Message) -> bool:
        if msg.arbitration_id not in self._unechoed_ids or msg.is_error_frame:
            return False
        key = (msg.arbitration_id, bytes(msg.data))
        if key not in self._unechoed:
            return False
        self._unechoed.remove(key)
        self._forget(key)
        return True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self._drop_echo:
            return self._bus.recv(timeout=timeout)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self._bus.recv(timeout=remaining)
            if msg is None or not self._is_echo(msg):
                return msg
            if remaining == 0.0:
                return None

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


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


def node_bus(bus: can.BusABC, cfg: dict[str, Any], *, frame_log: can.Listener | None = None) -> NodeBus:
    """``NodeBus`` over ``bus``: echoes dropped on ``udp_multicast``, sent frames logged to
    ``frame_log`` when given."""
    return NodeBus(bus, drop_echo=cfg.get("interface") == "udp_multicast", frame_log=frame_log)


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
    """A Zenoh publisher, or a publisher that drops everything when telemetry is off."""
    if getattr(args, "no_telemetry", False):
        return NullPublisher()
    path = getattr(args, "telemetry", None) or (section.config_path(base) if section.enabled else None)
    if path is None:
        return NullPublisher()
    session = open_session(path)
    stack.callback(session.close)
    publisher = TelemetryPublisher(session)
    stack.callback(publisher.close)
    return publisher
