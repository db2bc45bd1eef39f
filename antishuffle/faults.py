"""Fault injection between a service and its bus.

A fault is written ``KIND:MESSAGE[:PARAM][@START-END]`` (times in scenario seconds), e.g.
``drop:ESC_WheelSpeedRear@3.5-5`` or ``drop:ESC_WheelSpeedFront:0.2@3.5-5`` (a random 20 %).
``FaultInjectingBus`` wraps a python-can bus and applies the faults to the frames the
service sends; the scenario time comes from a clock the service provides.

Kinds implemented: ``drop`` (PARAM = probability, default 1: every frame in the window).
"""

from __future__ import annotations

import math
import random
import re
from collections.abc import Callable
from dataclasses import dataclass

import can

from antishuffle.bus import load_database

KINDS = ("drop",)
_SPEC = re.compile(r"^(?P<kind>[a-z_]+):(?P<message>[A-Za-z0-9_]+)(?::(?P<param>[^@]+))?"
                   r"(?:@(?P<start>[0-9.]+)-(?P<end>[0-9.]+))?$")


class FaultSpecError(ValueError):
    pass


@dataclass(frozen=True, slots=True)
class FaultSpec:
    kind: str
    message: str
    param: float | None = None
    start_s: float = 0.0
    end_s: float = math.inf

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


def parse_fault(text: str) -> FaultSpec:
    """``drop:ESC_WheelSpeedRear:0.5@3.5-5`` -> FaultSpec; errors say what is wrong."""
    match = _SPEC.match(text.strip())
    if not match:
        raise FaultSpecError(f"fault '{text}': expected KIND:MESSAGE[:PARAM][@START-END]")
    kind, message = match["kind"], match["message"]
    if kind not in KINDS:
        raise FaultSpecError(f"fault '{text}': unknown kind '{kind}' (known: {', '.join(KINDS)})")
    names = {m.name for m in load_database().messages}
    if message not in names:
        raise FaultSpecError(f"fault '{text}': unknown message '{message}' (known: {', '.join(sorted(names))})")
    param = None
    if match["param"] is not None:
        try:
            param = float(match["param"])
        except ValueError:
            raise FaultSpecError(f"fault '{text}': PARAM must be a number, got '{match['param']}'") from None
        if kind == "drop" and not 0.0 <= param <= 1.0:
            raise FaultSpecError(f"fault '{text}': drop probability must be in 0..1, got {param}")
    start = float(match["start"]) if match["start"] else 0.0
    end = float(match["end"]) if match["end"] else math.inf
    if end <= start:
        raise FaultSpecError(f"fault '{text}': the window must end after it starts")
    return FaultSpec(kind=kind, message=message, param=param, start_s=start, end_s=end)


class FaultInjectingBus:
    """A bus whose ``send`` applies the faults; everything else is the wrapped bus's."""

    def __init__(self, bus: can.BusABC, faults: list[FaultSpec], clock_s: Callable[[], float],
                 seed: int = 0) -> None:
        self._bus = bus
        self._faults = faults
        self._clock_s = clock_s
        self._rng = random.Random(seed)
        ids = {m.name: m.frame_id for m in load_database().messages}
        self._by_id: dict[int, list[FaultSpec]] = {}
        for fault in faults:
            self._by_id.setdefault(ids[fault.message], []).append(fault)
        self.injected: dict[str, int] = {}

    def send(self, msg: can.Message, timeout: float | None = None) -> bool:
        """Send ``msg`` unless a fault takes it; False when it was dropped."""
        t_s = self._clock_s()
        for fault in self._by_id.get(msg.arbitration_id, ()):
            if fault.active(t_s) and fault.kind == "drop":
                probability = 1.0 if fault.param is None else fault.param
                if self._rng.random() < probability:
                    key = f"{fault.kind}:{fault.message}"
                    self.injected[key] = self.injected.get(key, 0) + 1
                    return False
        self._bus.send(msg, timeout=timeout)
        return True

    def __getattr__(self, name: str):
        return getattr(self._bus, name)
