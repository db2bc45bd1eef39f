"""``antishuffle record``: a stand-alone logger for a live bus.

Writes every frame received on the bus to FILE, in the format of its extension (any
python-can writer: .blf .asc .log .trc .csv .db, .mf4 with asammdf), with a frame counter
on stderr (one updating line). Stops on SIGINT or SIGTERM, after ``--duration`` seconds or
``--count`` frames; the writer is stopped (flushed, closed, the BLF header written) on
every exit path, an error included.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path
from typing import TextIO

import can

from antishuffle.bus import open_bus
from antishuffle.bus.node import recv_frame
from antishuffle.buslog import log_writer
from antishuffle.service_support import log_path_argument
from antishuffle.shutdown import stop_on_signals

POLL_S = 0.1          # longest blocking receive: the stop flag is seen within this
REFRESH_S = 0.2       # counter line refresh


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=log_path_argument, metavar="FILE", help="output log; format by extension")
    parser.add_argument("--interface", required=True, choices=("socketcan", "udp_multicast", "virtual"))
    parser.add_argument("--channel", help="vcan0, an IPv4 multicast group, a virtual channel name")
    parser.add_argument("--port", type=int, help="udp_multicast port (default 43113)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after this many seconds")
    parser.add_argument("--count", type=int, metavar="N", help="stop after this many frames")
    parser.add_argument("--quiet", action="store_true", help="no counter line")


class _Counter:
    """The updating ``frames: N`` line on stderr (``\\r``, refreshed at most every REFRESH_S)."""

    def __init__(self, stream: TextIO | None = None, enabled: bool = False) -> None:
        self.frames = 0
        self.unreadable = 0     # datagrams on the bus that were no CAN frame (bus.node.recv_frame)
        self._stream = stream
        self._enabled = enabled
        self._last = 0.0
        self._t0 = time.monotonic()

    def count_unreadable(self) -> None:
        self.unreadable += 1

    def show(self, *, force: bool = False) -> None:
        now = time.monotonic()
        if not self._enabled or (not force and now - self._last < REFRESH_S):
            return
        self._last = now
        frames = self.frames
        rate = frames / (now - self._t0) if now > self._t0 else 0.0
        self._stream.write(f"\rframes: {frames}  ({now - self._t0:.1f} s, {rate:.0f}/s)")
        self._stream.flush()


def record(bus: can.BusABC, writer: can.Listener, stop, *, duration_s: float | None = None,
           count: int | None = None, counter: _Counter | None = None) -> int:
    """Receive into ``writer`` until ``stop`` is set, ``duration_s`` passed or ``count``
    frames; returns the number of frames written (also kept in ``counter.frames``)."""
    counter = counter if counter is not None else _Counter()
    deadline = None if duration_s is None else time.monotonic() + duration_s
    while not stop.is_set() and (count is None or counter.frames < count):
        timeout = POLL_S
        if deadline is not None:
            timeout = min(timeout, deadline - time.monotonic())
            if timeout <= 0.0:
                break
        msg = recv_frame(bus, timeout=timeout, on_unreadable=counter.count_unreadable)
        if msg is not None:
            writer.on_message_received(msg)
            counter.frames += 1
        counter.show()
    return counter.frames


def run(args: argparse.Namespace) -> int:
    if args.count is not None and args.count <= 0:
        print("error: --count must be > 0", file=sys.stderr)
        return 2
    cfg = {"interface": args.interface}
    if args.channel:
        cfg["channel"] = args.channel
    if args.port:
        cfg["port"] = args.port
    path: Path = args.file
    counter = _Counter(sys.stderr, enabled=not args.quiet)
    t0 = time.monotonic()
    with stop_on_signals() as stop, contextlib.ExitStack() as stack:
        bus = open_bus(cfg, receive_fd=True)   # a logger records CAN FD frames too
        stack.callback(bus.shutdown)
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = log_writer(path)          # an .mf4 gets the DBC attached when it is stopped
        stack.callback(writer.stop)
        print(f"record: {args.interface}:{cfg.get('channel', 'default')} -> {path}; recording", flush=True)
        try:
            record(bus, writer, stop, duration_s=args.duration, count=args.count, counter=counter)
        finally:
            counter.show(force=True)
            if not args.quiet:
                sys.stderr.write("\n")
    why = f"on {stop.signal.name}" if stop.signal is not None else "done"
    unreadable = (f"; {counter.unreadable} datagrams on the bus were no CAN frame, not written"
                  if counter.unreadable else "")
    print(f"record: {counter.frames} frames in {time.monotonic() - t0:.1f} s to {path} ({why}){unreadable}",
          flush=True)
    return 0
