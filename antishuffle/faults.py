"""Fault injection between a service and its bus.

A fault is written ``KIND:MESSAGE[:PARAM][@START-END]`` (times in scenario seconds; a
window without an end runs to the end), e.g. ``drop:ESC_WheelSpeedRear@3.5-5``,
``drop:ESC_WheelSpeedFront:0.2@3.5-5`` (a random 20 %), ``silence:*@4-5``.
``FaultInjectingBus`` wraps a python-can bus and applies the faults to the frames the
service *sends*; the time comes from a clock the service provides (scenario seconds).

Kinds (PARAM in brackets, with its default):

    drop[:p=1]           lose the frame with probability p (p = 1: a burst loss)
    drop_nth[:n=3]       lose every n-th frame of the message in the window (n >= 2: single
                         losses only, never two in a row; deterministic)
    delay[:ms=30]        send it ms later                     (released by the next send/recv)
    jitter[:ms=10]       send it a uniform 0..ms later
    duplicate            send it twice
    reorder              hold it and send it after the next frame of the same id
    corrupt[:offset=30]  add offset to its first payload signal, CRC recomputed (valid)
    corrupt_crc          flip one payload bit, CRC left stale (invalid)
    counter_repeat       send it with the previous frame's counter (CRC valid)
    counter_skip[:n=3]   skip n counter values (CRC valid)
    wrong_dlc[:dlc=6]    truncate the frame to dlc bytes
    stuck                freeze the payload at its value at the onset (counter, CRC valid)
    out_of_range         first payload signal at its largest raw value, beyond the DBC max
    babble[:n=20]        n frames of ids not in the DBC per frame sent (a babbling node); MESSAGE *
    foreign[:nm=100]     a third node also sends MESSAGE (e.g. ASC_TorqueComp) with nm in its
                         first signal and a CRC over the wrong data id (it does not know it)
    silence              no frame at all; MESSAGE *

Restarting a process mid-run is not a frame fault: ``antishuffle.apps.crossprocess`` does it
(``--kill-ecu-at``, ``--restart-plant-at``).
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Callable
from dataclasses import dataclass

import can

from antishuffle.bus import e2e, load_database
from antishuffle.bus.contract import COMPENSATION_MESSAGE, ECU_NODE, TRIGGER_MESSAGE
from antishuffle.errors import FaultSpecError

DEFAULT_PARAM = {"drop": 1.0, "drop_nth": 3.0, "delay": 30.0, "jitter": 10.0, "corrupt": 30.0, "counter_skip": 3.0,
                 "wrong_dlc": 6.0, "babble": 20.0, "foreign": 100.0}
KINDS = ("drop", "drop_nth", "delay", "jitter", "duplicate", "reorder", "corrupt", "corrupt_crc", "counter_repeat",
         "counter_skip", "wrong_dlc", "stuck", "out_of_range", "babble", "foreign", "silence")
ANY_MESSAGE_KINDS = ("babble", "silence")
_SPEC = re.compile(r"^(?P<kind>[a-z_]+):(?P<message>\*|[A-Za-z0-9_]+)(?::(?P<param>[^@]+))?"
                   r"(?:@(?P<start>[0-9.]+)(?:-(?P<end>[0-9.]+))?)?$")
_UNKNOWN_ID_BASE = 0x7A0  # babble ids: above every DBC id, below 0x800


@dataclass(frozen=True, slots=True)
class FaultSpec:
    kind: str
    message: str           # a DBC message name, or "*" for babble/silence
    param: float
    start_s: float = 0.0
    end_s: float = math.inf

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def __str__(self) -> str:
        end = "" if math.isinf(self.end_s) else f"-{self.end_s:g}"
        return f"{self.kind}:{self.message}:{self.param:g}@{self.start_s:g}{end}"


def parse_fault(text: str) -> FaultSpec:
    """``drop:ESC_WheelSpeedRear:0.5@3.5-5`` -> FaultSpec; an error says what is wrong."""
    match = _SPEC.match(text.strip())
    if not match:
        raise FaultSpecError(f"fault '{text}': expected KIND:MESSAGE[:PARAM][@START-END]")
    kind, message = match["kind"], match["message"]
    if kind not in KINDS:
        raise FaultSpecError(f"fault '{text}': unknown kind '{kind}' (known: {', '.join(KINDS)})")
    names = {m.name for m in load_database().messages}
    if message == "*" and kind not in ANY_MESSAGE_KINDS:
        raise FaultSpecError(f"fault '{text}': '{kind}' needs a message name, not '*'")
    if message != "*" and message not in names:
        raise FaultSpecError(f"fault '{text}': unknown message '{message}' (known: {', '.join(sorted(names))}, *)")
    param = DEFAULT_PARAM.get(kind, 0.0)
    if match["param"] is not None:
        try:
            param = float(match["param"])
        except ValueError:
            raise FaultSpecError(f"fault '{text}': PARAM must be a number, got '{match['param']}'") from None
    if kind == "drop" and not 0.0 <= param <= 1.0:
        raise FaultSpecError(f"fault '{text}': drop probability must be in 0..1, got {param}")
    if kind == "drop_nth" and not (param >= 1 and param.is_integer()):
        raise FaultSpecError(f"fault '{text}': drop_nth needs a whole n >= 1 (every n-th frame), got {param}")
    if kind == "wrong_dlc" and not (0 <= param <= 8 and param.is_integer()):
        raise FaultSpecError(f"fault '{text}': wrong_dlc needs a DLC 0..8, got {param}")
    if kind in ("delay", "jitter", "babble", "counter_skip") and param < 0:
        raise FaultSpecError(f"fault '{text}': PARAM must not be negative")
    start = float(match["start"]) if match["start"] else 0.0
    end = float(match["end"]) if match["end"] else math.inf
    if end <= start:
        raise FaultSpecError(f"fault '{text}': the window must end after it starts")
    return FaultSpec(kind=kind, message=message, param=param, start_s=start, end_s=end)


def explains_missing_answer(fault: FaultSpec, t_s: float, period_s: float) -> bool:
    """Whether ``fault`` can have cost the answer of the period starting at ``t_s``: it acts
    then (or up to two periods before: a delayed frame, the plant's wait) on the answer's path,
    the trigger frame that starts the ECU's cycle, the ECU's ASC_TorqueComp, or every frame."""
    on_path = fault.message in ("*", TRIGGER_MESSAGE, COMPENSATION_MESSAGE) and fault.kind != "babble"
    return on_path and fault.start_s - 1e-9 <= t_s < fault.end_s + 2 * period_s


def faults_for_node(faults: list[FaultSpec], node: str) -> list[FaultSpec]:
    """The faults a node's bus wrapper applies: those on the messages it sends (by the DBC),
    ``silence`` on every node; ``babble`` and ``foreign`` (sent through the intruder
    connection) from the plant's side."""
    senders = {m.name: m.senders[0] for m in load_database().messages}
    chosen = []
    for fault in faults:
        if fault.kind == "foreign":
            if node != ECU_NODE:
                chosen.append(fault)
        elif fault.message == "*":
            if fault.kind == "silence" or node != ECU_NODE:
                chosen.append(fault)
        elif (senders[fault.message] == ECU_NODE) == (node == ECU_NODE):
            chosen.append(fault)
    return chosen


class FaultInjectingBus:
    """A bus whose ``send`` applies the faults; ``recv`` also releases delayed frames.
    Everything else is the wrapped bus's.  ``injected`` counts what was done, per fault."""

    def __init__(self, bus: can.BusABC, faults: list[FaultSpec], clock_s: Callable[[], float],
                 seed: int = 0, intruder: can.BusABC | None = None) -> None:
        self._bus = bus
        # forged frames come from a third node: a connection of its own to the same bus,
        # so that both services see them
        self._intruder = intruder
        self._clock_s = clock_s
        self._rng = random.Random(seed)
        self._db = load_database()
        self._e2e = e2e.e2e_table(self._db)
        ids = {m.name: m.frame_id for m in self._db.messages}
        self._for_id: dict[int, list[FaultSpec]] = {}
        self._for_all: list[FaultSpec] = []
        for fault in faults:
            if fault.message == "*":
                self._for_all.append(fault)
            else:
                self._for_id.setdefault(ids[fault.message], []).append(fault)
        self._foreign = [f for f in faults if f.kind == "foreign"]
        if self._foreign and intruder is None:
            raise FaultSpecError("a 'foreign' fault needs an intruder bus (a second connection to the bus)")
        self._delayed: list[tuple[float, can.Message]] = []
        self._held: dict[int, can.Message] = {}
        self._last_sent: dict[int, can.Message] = {}
        self._frozen: dict[tuple[int, float], dict] = {}
        self._skew: dict[int, int] = {}
        self._seen: dict[FaultSpec, int] = {}      # drop_nth: frames of the message in the window
        self.injected: dict[str, int] = {}

    # -- the bus interface -----------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> bool:
        """Send ``msg`` through the faults; False when it did not go out (now)."""
        t_s = self._clock_s()
        self._release_due(t_s, timeout)
        for fault in self._for_all:
            if fault.active(t_s):
                self._count(fault)
                if fault.kind == "silence":
                    return False
                self._babble(int(fault.param), timeout)
        for fault in self._foreign:
            if fault.active(t_s):
                self._count(fault)
                self._intruder.send(self._forged(fault), timeout=timeout)
        out = [msg]
        for fault in self._for_id.get(msg.arbitration_id, ()):
            if fault.active(t_s) and fault.kind != "foreign":
                out = [m for frame in out for m in self._apply(fault, frame, t_s)]
        for frame in out:
            self._bus.send(frame, timeout=timeout)
            self._last_sent[frame.arbitration_id] = frame
        return bool(out) and out[0] is msg

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self._release_due(self._clock_s(), None)
        if self._delayed and timeout is not None:
            timeout = min(timeout, 0.001)  # come back soon to release the delayed frames
        return self._bus.recv(timeout=timeout)

    def __getattr__(self, name: str):
        return getattr(self._bus, name)

    # -- one fault on one frame ------------------------------------------------------------
    def _apply(self, fault: FaultSpec, msg: can.Message, t_s: float) -> list[can.Message]:
        kind = fault.kind
        if kind == "drop":
            if self._rng.random() >= fault.param:
                return [msg]
            self._count(fault)
            return []
        if kind == "drop_nth":
            self._seen[fault] = self._seen.get(fault, 0) + 1
            if self._seen[fault] % int(fault.param):
                return [msg]
            self._count(fault)
            return []
        self._count(fault)
        if kind in ("delay", "jitter"):
            delay_s = fault.param / 1e3 * (self._rng.random() if kind == "jitter" else 1.0)
            self._delayed.append((t_s + delay_s, msg))
            return []
        if kind == "duplicate":
            return [msg, _copy(msg)]
        if kind == "reorder":
            held = self._held.pop(msg.arbitration_id, None)
            if held is None:
                self._held[msg.arbitration_id] = msg
                return []
            return [msg, held]
        if kind == "corrupt_crc":
            data = bytearray(msg.data)
            data[-1] ^= 0x01
            return [_copy(msg, data=bytes(data))]
        if kind == "wrong_dlc":
            return [_copy(msg, data=bytes(msg.data[: int(fault.param)]))]
        return [self._reencoded(fault, msg)]

    def _reencoded(self, fault: FaultSpec, msg: can.Message) -> can.Message:
        """A frame with changed content and a valid CRC (the sender's E2E is fooled)."""
        message = self._db.get_message_by_frame_id(msg.arbitration_id)
        values = message.decode(bytes(msg.data), decode_choices=False, scaling=False)
        first = next(s for s in message.signals if s.name not in (e2e.CRC_SIGNAL, e2e.COUNTER_SIGNAL))
        modulus = self._e2e[message.name].counter_modulus
        if fault.kind == "corrupt":
            values[first.name] += round(fault.param / first.scale)
        elif fault.kind == "out_of_range":
            values[first.name] = (1 << first.length) - 1 if not first.is_signed else (1 << (first.length - 1)) - 1
        elif fault.kind == "stuck":
            frozen = self._frozen.setdefault((msg.arbitration_id, fault.start_s), dict(values))
            values = {**frozen, e2e.COUNTER_SIGNAL: values[e2e.COUNTER_SIGNAL]}
        elif fault.kind == "counter_repeat":
            previous = self._last_sent.get(msg.arbitration_id)
            if previous is not None:
                values[e2e.COUNTER_SIGNAL] = message.decode(bytes(previous.data), decode_choices=False,
                                                            scaling=False)[e2e.COUNTER_SIGNAL]
        elif fault.kind == "counter_skip":
            skew = self._skew.get(msg.arbitration_id, 0) + int(fault.param)
            self._skew[msg.arbitration_id] = skew
            values[e2e.COUNTER_SIGNAL] = (values[e2e.COUNTER_SIGNAL] + skew) % modulus
        data = bytearray(message.encode({**values, e2e.CRC_SIGNAL: 0}, scaling=False, strict=False))
        e2e.protect(data, self._e2e[message.name])
        return _copy(msg, data=bytes(data))

    def _forged(self, fault: FaultSpec) -> can.Message:
        """A frame of ``fault.message`` from a node that does not know the data id."""
        message = self._db.get_message_by_name(fault.message)
        values = {s.name: 0 for s in message.signals}
        first = next(s for s in message.signals if s.name not in (e2e.CRC_SIGNAL, e2e.COUNTER_SIGNAL))
        values[first.name] = fault.param
        for s in message.signals:  # enumerations/flags: the "applying" values a forger wants
            if s.name == "Active":
                values[s.name] = 1
            elif s.name == "Mode":
                values[s.name] = 1
        values[e2e.COUNTER_SIGNAL] = self._rng.randrange(self._e2e[message.name].counter_modulus)
        data = bytearray(message.encode(values, scaling=True, strict=False))
        config = self._e2e[message.name]
        e2e.protect(data, e2e.E2EConfig(profile=config.profile, length_bytes=config.length_bytes,
                                        data_id=config.data_id ^ 0x5A5A, data_id_list=config.data_id_list))
        return can.Message(arbitration_id=message.frame_id, data=bytes(data), is_extended_id=False)

    def _babble(self, count: int, timeout: float | None) -> None:
        for _ in range(count):
            frame_id = _UNKNOWN_ID_BASE + self._rng.randrange(0x60)
            data = bytes(self._rng.randrange(256) for _ in range(self._rng.randrange(9)))
            self._bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False),
                           timeout=timeout)

    def _release_due(self, t_s: float, timeout: float | None) -> None:
        due = [m for when, m in self._delayed if when <= t_s]
        if due:
            self._delayed = [(when, m) for when, m in self._delayed if when > t_s]
            for msg in due:
                self._bus.send(msg, timeout=timeout)

    def _count(self, fault: FaultSpec) -> None:
        key = str(fault)
        self.injected[key] = self.injected.get(key, 0) + 1


def _copy(msg: can.Message, data: bytes | None = None) -> can.Message:
    payload = bytes(msg.data) if data is None else data
    return can.Message(arbitration_id=msg.arbitration_id, data=payload, dlc=len(payload),
                       is_extended_id=msg.is_extended_id, timestamp=msg.timestamp)
