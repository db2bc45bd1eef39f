"""A node's frame log: each frame once, sent and received, stamped from one clock (the
wire's receive stamps, a sent frame by its own echo), never going back in time; or, in
lockstep, every frame stamped from the lockstep clock."""

from __future__ import annotations

import itertools
import sys
import threading

import can
import pytest

from antishuffle.bus import open_bus
from antishuffle.bus.node import LockstepClock, NodeBus, echo_config, recv_frame, start_epoch


class ListLog(can.Listener):
    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)


_channels = itertools.count()


def _pair(logging: bool = True, clock=None):
    """A logging node A and a plain node B on one virtual channel."""
    cfg = {"interface": "virtual", "channel": f"node-{next(_channels)}"}
    opened, echoes = echo_config(cfg, logging=logging and clock is None)
    log = ListLog()
    a = NodeBus(open_bus(opened), echoes=echoes, frame_log=log if logging else None, clock=clock,
                serialize_sends=True)
    b = NodeBus(open_bus(cfg), echoes=False, serialize_sends=True)
    return a, b, log


def _frame(frame_id: int, k: int) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=bytes([k % 256] * 8), is_extended_id=False)


def test_sent_frames_carry_their_echo_stamp_and_the_log_never_goes_back():
    a, b, log = _pair()
    try:
        for k in range(50):
            a.send(_frame(0x111, k))
            trigger = b.recv(timeout=1.0)
            b.send(_frame(0x120, k))
            answer = a.recv(timeout=1.0)
            assert answer is not None and answer.arbitration_id == 0x120    # the echo is not handed on
            sent = [m for m in log.frames if m.arbitration_id == 0x111]
            assert sent[-1].timestamp == trigger.timestamp                   # one clock: B's receive stamp
        a.flush()
        stamps = [m.timestamp for m in log.frames]
        assert len(log.frames) == 100 and stamps == sorted(stamps)
        assert [m.is_rx for m in log.frames[:2]] == [False, True]
        triggers = [m.timestamp for m in log.frames if m.arbitration_id == 0x111]
        answers = [m.timestamp for m in log.frames if m.arbitration_id == 0x120]
        assert all(b_ >= a_ for a_, b_ in zip(triggers, answers))          # no negative latency
        assert a.echoes_missing == 0
    finally:
        a.shutdown()
        b.shutdown()


def test_frames_that_arrived_while_the_node_was_busy_come_first():
    """A node that sends while frames wait in its queue logs those first (by their earlier
    stamps), then its own frame by its echo: the order of the wire, not of the node's work."""
    a, b, log = _pair()
    try:
        for k in range(5):
            b.send(_frame(0x120, k))          # A is busy: they queue
        a.send(_frame(0x111, 0))
        while a.recv(timeout=0.05) is not None:
            pass
        assert [m.arbitration_id for m in log.frames] == [0x120] * 5 + [0x111]
        stamps = [m.timestamp for m in log.frames]
        assert stamps == sorted(stamps)
    finally:
        a.shutdown()
        b.shutdown()


def test_a_frame_of_another_node_with_an_own_id_is_kept():
    a, b, log = _pair()
    try:
        b.send(_frame(0x111, 7))              # same id as A's frames, not sent by A
        a.send(_frame(0x111, 8))
        got = [a.recv(timeout=1.0) for _ in range(1)]
        a.flush()
        assert [bytes(m.data)[0] for m in got] == [7]
        assert [(m.is_rx, bytes(m.data)[0]) for m in log.frames] == [(True, 7), (False, 8)]
    finally:
        a.shutdown()
        b.shutdown()


def test_flush_logs_a_frame_whose_echo_never_came_with_its_send_stamp():
    bus = open_bus({"interface": "virtual", "channel": f"node-{next(_channels)}"})   # no echo
    log = ListLog()
    node = NodeBus(bus, echoes=True, frame_log=log)     # told to expect echoes that never come
    try:
        node.send(_frame(0x120, 1))
        assert log.frames == []
        node.flush(timeout_s=0.05)
        assert len(log.frames) == 1 and not log.frames[0].is_rx and node.echoes_missing == 1
    finally:
        bus.shutdown()


def test_without_an_echo_a_sent_frame_is_stamped_before_the_send():
    stamps = []

    class Recording(can.BusABC):
        def __init__(self):
            super().__init__(channel="x")

        def send(self, msg, timeout=None):
            import time
            stamps.append(time.time())

        def _recv_internal(self, timeout):
            return None, False

    log = ListLog()
    node = NodeBus(Recording(), echoes=False, frame_log=log)
    node.send(_frame(0x120, 1))
    assert len(log.frames) == 1 and log.frames[0].timestamp <= stamps[0]


def test_lockstep_stamps_every_frame_with_the_clock():
    epoch = start_epoch(1_767_225_600.1234)        # 2026-01-01T00:00:00.123 UTC
    assert epoch == pytest.approx(1_767_225_600.123)
    clock = LockstepClock(epoch)
    a, b, log = _pair(clock=clock)
    try:
        for k in range(3):
            clock.at(0.02 * k)
            a.send(_frame(0x111, k))
            b.recv(timeout=1.0)
            b.send(_frame(0x120, k))
            a.recv(timeout=1.0)
        assert [m.timestamp for m in log.frames] == pytest.approx([epoch, epoch, epoch + 0.02, epoch + 0.02,
                                                                    epoch + 0.04, epoch + 0.04])
        assert [m.is_rx for m in log.frames] == [False, True] * 3
    finally:
        a.shutdown()
        b.shutdown()


def test_two_threads_sending_on_a_virtual_bus_keep_stamp_order():
    a, b, log = _pair()
    c = NodeBus(open_bus({"interface": "virtual", "channel": b.channel_info.split()[-1]}), echoes=False,
                serialize_sends=True)
    try:
        def burst(node, frame_id):
            for k in range(300):
                node.send(_frame(frame_id, k))

        threads = [threading.Thread(target=burst, args=(b, 0x100)), threading.Thread(target=burst, args=(c, 0x110))]
        interval = sys.getswitchinterval()
        sys.setswitchinterval(1e-6)            # switch threads as often as possible: provoke the race
        try:
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        finally:
            sys.setswitchinterval(interval)
        while a.recv(timeout=0.05) is not None:
            pass
        stamps = [m.timestamp for m in log.frames]
        assert len(stamps) == 600 and stamps == sorted(stamps)
    finally:
        for node in (a, b, c):
            node.shutdown()


class _StrayBus(can.BusABC):
    """Delivers ``items`` in order: a message, or an exception raised from ``recv`` the way
    python-can's udp_multicast raises for a datagram it cannot unpack."""

    def __init__(self, items) -> None:
        self._items = list(items)
        super().__init__(channel="stray")

    def _recv_internal(self, timeout):
        if not self._items:
            return None, False
        item = self._items.pop(0)
        if isinstance(item, BaseException):
            raise can.CanOperationError("could not unpack received message") from item
        return item, False

    def send(self, msg, timeout=None) -> None:
        raise NotImplementedError


def test_a_datagram_that_is_no_frame_is_dropped_and_counted():
    frame = _frame(0x111, 1)
    node = NodeBus(_StrayBus([ValueError("the DLC and the length of the data must match"), frame]), echoes=False)
    assert node.recv(timeout=1.0) is frame            # the stray is skipped within the same call
    assert node.unreadable_frames == 1
    node = NodeBus(_StrayBus([ValueError("bad")]), echoes=False)
    assert node.recv(timeout=0.0) is None and node.unreadable_frames == 1   # a poll returns at once


def test_a_failing_bus_still_raises():
    failing = _StrayBus([OSError(100, "Network is down")])
    with pytest.raises(can.CanOperationError):
        recv_frame(failing, timeout=0.0)
    counted = []
    assert recv_frame(_StrayBus([TypeError("not msgpack")]), 0.0, on_unreadable=lambda: counted.append(1)) is None
    assert counted == [1]
