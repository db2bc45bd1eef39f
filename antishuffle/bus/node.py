"""The bus as one node sees it, and that node's frame log: every frame it sends or receives,
each once, stamped from one clock.

A CAN controller sees the frames it sends. ``NodeBus`` wraps a python-can bus and logs
every frame the node receives (``is_rx`` True) and every frame it sends (``is_rx`` False):

* **wire stamps** (realtime, the default): a received frame keeps the bus's receive time
  stamp (the kernel's, on socketcan and udp_multicast). A sent frame gets the receive time
  stamp of its own echo where the interface delivers one: udp_multicast always loops a
  sender's frames back, socketcan and virtual do when the bus is opened with
  ``receive_own_messages`` (``echo_config`` asks for it). Everything is logged in the order
  the node reads it from its one receive queue, so the stamps of a log never go back, and an
  answer is never stamped before the frame it answers. Without an echo a sent frame is
  stamped just before it is handed to the bus.
* **a clock** (lockstep: a start epoch plus simulated time, ``LockstepClock``): every frame
  is stamped with ``clock()`` when it is sent or received.

The echo of a sent frame is the next received frame with its id and data among the last
``ECHO_WINDOW`` frames sent; it is logged as the sent frame and not handed on, so the node
sees each frame once. A frame of another sender, even with one of this node's ids, is kept
(it is not one this node sent). ``flush()`` (on exit) waits briefly for the echoes still
outstanding; a sent frame whose echo never came is logged with its send stamp and counted
in ``echoes_missing``.

What the bus delivers but no CAN frame can be -- a udp_multicast datagram of another
program, a frame with a DLC that disagrees with its data, an 11-bit id above 0x7FF -- is
dropped by ``recv_frame`` (as python-can drops a CAN FD frame on a classic bus) and counted
in ``unreadable_frames``; python-can itself raises, and a service would die of one stray
datagram.  It is not logged: python-can gives no receive stamp for it, and a stamp taken
later would put it after frames that arrived behind it.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import can

ECHOING_INTERFACES = ("udp_multicast",)          # always loop a sender's frames back to it
ECHO_ON_REQUEST = ("socketcan", "virtual")       # do so with receive_own_messages

# python-can's virtual bus stamps a frame (time.time()) and then puts it into every
# receiver's queue: two threads sending at once could enqueue in the other order than they
# stamped. The sends of all virtual NodeBus objects of a process go one at a time.
_VIRTUAL_SEND = threading.Lock()


class LockstepClock:
    """Log time of a lockstep run: ``epoch_s`` (the run's start, a Unix time) plus the
    simulated time of the cycle in progress, set by the service with ``at(sim_s)``."""

    def __init__(self, epoch_s: float) -> None:
        self.epoch_s = float(epoch_s)
        self._sim_s = 0.0

    def at(self, sim_s: float) -> None:
        self._sim_s = float(sim_s)

    def __call__(self) -> float:
        return self.epoch_s + self._sim_s


def recv_frame(bus: can.BusABC, timeout: float | None = None,
               on_unreadable: Callable[[], None] | None = None) -> can.Message | None:
    """``bus.recv(timeout)``; a received datagram that is not a CAN frame gives None (and a
    call of ``on_unreadable``).  A failing bus (python-can's error caused by an ``OSError``:
    the interface went down) still raises."""
    try:
        return bus.recv(timeout=timeout)
    except can.CanOperationError as exc:
        if exc.__cause__ is None or isinstance(exc.__cause__, OSError):
            raise
        if on_unreadable is not None:
            on_unreadable()
        return None


def start_epoch(now_s: float | None = None) -> float:
    """The default start epoch of a lockstep log: now, to the whole millisecond (a BLF
    header stores the start time in milliseconds)."""
    return int((time.time() if now_s is None else now_s) * 1000) / 1000.0


def echo_config(cfg: Mapping[str, Any], logging: bool) -> tuple[dict[str, Any], bool]:
    """The bus configuration to open for a node that logs with wire stamps, and whether its
    bus will echo the node's own frames."""
    cfg = dict(cfg)
    interface = cfg.get("interface")
    if interface in ECHOING_INTERFACES:
        return cfg, True
    if logging and interface in ECHO_ON_REQUEST:
        cfg["receive_own_messages"] = True
    return cfg, bool(cfg.get("receive_own_messages", False))


class NodeBus:
    """A python-can bus plus the node's frame log (see the module doc). ``echoes``: the bus
    delivers this node's own frames back to it; ``clock``: stamp every frame with it
    instead of the wire's stamps. Everything else is the wrapped bus's."""

    ECHO_WINDOW = 64
    FLUSH_S = 0.2

    def __init__(self, bus: can.BusABC, *, echoes: bool, frame_log: can.Listener | None = None,
                 clock: Callable[[], float] | None = None, serialize_sends: bool = False) -> None:
        self._bus = bus
        self._echoes = echoes
        self._frame_log = frame_log
        self._clock = clock
        self._lock = _VIRTUAL_SEND if serialize_sends else None
        self._pending: collections.deque[tuple[int, bytes, can.Message]] = collections.deque()
        self.echoes_missing = 0
        self.unreadable_frames = 0   # received datagrams that were no CAN frame (dropped)

    # -- sending ---------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        sent = _copy(msg, timestamp=self._clock() if self._clock is not None else time.time(), is_rx=False)
        if self._lock is not None:
            with self._lock:
                self._bus.send(msg, timeout=timeout)
        else:
            self._bus.send(msg, timeout=timeout)
        if self._echoes:
            if len(self._pending) >= self.ECHO_WINDOW:   # an echo that never came
                self._log_unechoed(self._pending.popleft()[2])
            self._pending.append((msg.arbitration_id, bytes(msg.data), sent))
        if self._frame_log is not None and (self._clock is not None or not self._echoes):
            self._frame_log.on_message_received(sent)

    def _take_echo(self, msg: can.Message) -> can.Message | None:
        """The sent frame ``msg`` is the echo of, removed from the outstanding ones."""
        if msg.is_error_frame or not self._pending:
            return None
        key = (msg.arbitration_id, bytes(msg.data))
        for index, (frame_id, data, sent) in enumerate(self._pending):
            if (frame_id, data) == key:
                del self._pending[index]
                return sent
        return None

    def _log_unechoed(self, sent: can.Message) -> None:
        self.echoes_missing += 1
        if self._frame_log is not None and self._clock is None:
            self._frame_log.on_message_received(sent)

    # -- receiving -------------------------------------------------------------------------
    def recv(self, timeout: float | None = None) -> can.Message | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            unreadable_before = self.unreadable_frames
            msg = recv_frame(self._bus, timeout=remaining, on_unreadable=self._count_unreadable)
            if msg is None:
                if self.unreadable_frames != unreadable_before and remaining != 0.0:
                    continue     # wait on for a frame until the timeout
                return None
            sent = self._take_echo(msg) if self._echoes else None
            if sent is None:
                if self._frame_log is not None:
                    self._frame_log.on_message_received(
                        msg if self._clock is None else _copy(msg, timestamp=self._clock(), is_rx=True))
                return msg
            if self._frame_log is not None and self._clock is None:
                self._frame_log.on_message_received(_copy(sent, timestamp=msg.timestamp, is_rx=False))
            if remaining == 0.0:
                return None

    def _count_unreadable(self) -> None:
        self.unreadable_frames += 1

    def flush(self, timeout_s: float | None = None) -> None:
        """Read the echoes of the frames sent last (and log whatever else arrives) for up to
        ``timeout_s``; a sent frame still without its echo is logged with its send stamp."""
        deadline = time.monotonic() + (self.FLUSH_S if timeout_s is None else timeout_s)
        try:
            while self._pending and (remaining := deadline - time.monotonic()) > 0.0:
                self.recv(timeout=remaining)
        except can.CanError:
            pass                     # the bus went away: log what is known
        while self._pending:
            self._log_unechoed(self._pending.popleft()[2])

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


def _copy(msg: can.Message, *, timestamp: float, is_rx: bool) -> can.Message:
    return can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id, data=bytes(msg.data), dlc=msg.dlc,
                       is_extended_id=msg.is_extended_id, is_error_frame=msg.is_error_frame,
                       is_remote_frame=msg.is_remote_frame, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator, channel=msg.channel, is_rx=is_rx)


__all__ = ["ECHOING_INTERFACES", "LockstepClock", "NodeBus", "echo_config", "start_epoch"]
