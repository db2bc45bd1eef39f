"""The hand-over of a validated calibration from the calibration thread to the 50 Hz task.

``submit`` (calibration thread) validates and stages, ``take_update`` (control task, at the
start of a cycle) hands over everything staged since the last cycle as one set, which the
task swaps in whole (``AntiShuffleController.recalibrated``), then reports with
``applied``.  A cycle therefore runs entirely on one parameter set.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from ecu.calibration.checks import CalibrationError
from ecu.calibration.parameter_set import CalibrationSet
from ecu.calibration.table import Change
from ecu.config import EcuSettings


@dataclass(frozen=True, slots=True)
class Request:
    """One write, validated: the changes it makes (empty when it changed nothing)."""

    request_id: str
    source: str                  # the writer's own label (e.g. user@host): claimed, not checked
    changes: tuple[Change, ...]
    received_unix_s: float
    writer: str = ""             # who the transport authenticated (a certificate CN, "xcp"), if known


@dataclass(frozen=True, slots=True)
class Update:
    """Everything validated since the last cycle boundary, as the set to run on from now."""

    calibration: CalibrationSet
    requests: tuple[Request, ...]

    @property
    def settings(self) -> EcuSettings:
        return self.calibration.settings


@dataclass(frozen=True, slots=True)
class Applied:
    """A request as the control task applied it."""

    request: Request
    cycle: int             # the first cycle (0-based; = ecu/telemetry seq) run on the new values
    t_s: float             # ECU time base, at the start of that cycle
    unix_time_s: float
    change_count: int      # changes applied since start, this request's included


class CalibrationExchange:
    """Validated parameter sets, from the calibration thread to the 50 Hz task.

    ``submit`` runs on the calibration thread; ``take_update`` and ``applied`` on the control
    task, once per cycle at most, before the cycle computes anything.  ``on_applied`` is
    called on the control task for every applied request: it must not block (hand the record
    to another thread).  ``running`` is the set the control task runs on.
    """

    def __init__(self, initial: CalibrationSet, *, writes_enabled: bool,
                 on_applied: Callable[[Applied], None] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.writes_enabled = writes_enabled
        self._on_applied = on_applied
        self._clock = clock
        self._lock = threading.Lock()
        # Writers come from several threads (the Zenoh worker, the XCP transports): one submit
        # at a time, so that each is validated against what the one before it staged.
        self._submit_lock = threading.Lock()
        self._running = initial
        self._latest = initial                 # running plus everything staged (calibration thread)
        self._pending: Update | None = None     # guarded by _lock
        self.change_count = 0                  # written by the control task only

    @property
    def running(self) -> CalibrationSet:
        return self._running

    @property
    def latest(self) -> CalibrationSet:
        """What the next cycle will run on (the running set plus what is staged)."""
        return self._latest

    def submit(self, changes: Mapping[str, Any], *, source: str, request_id: str, writer: str = "") -> Request:
        """Validate ``changes`` against the latest set and stage them for the next cycle: the
        one decision point of every writer (Zenoh, XCP).

        Raises ``CalibrationError`` (nothing staged) when writes are disabled or a value is
        invalid; so does any other exception while validating (the reason names it): a write
        is refused, never half taken.  A request whose values equal the current ones is
        returned with no changes and stages nothing.
        """
        if not self.writes_enabled:
            raise CalibrationError("", "calibration writes are disabled in this ECU's config "
                                       "([calibration] writes = false)")
        with self._submit_lock:
            return self._stage(changes, source=source, request_id=request_id, writer=writer)

    def _stage(self, changes: Mapping[str, Any], *, source: str, request_id: str, writer: str) -> Request:
        try:
            new_set, changed = self._latest.with_changes(changes)
        except CalibrationError:
            raise
        except Exception as exc:  # noqa: BLE001 - whatever a value does to the checks, it is refused
            raise CalibrationError("", f"the write could not be validated ({type(exc).__name__}: "
                                       f"{str(exc)[:120]})") from None
        request = Request(request_id=request_id, source=source, changes=changed, received_unix_s=self._clock(),
                          writer=writer)
        if not changed:
            return request
        with self._lock:
            previous = self._pending.requests if self._pending is not None else ()
            self._pending = Update(calibration=new_set, requests=previous + (request,))
            self._latest = new_set
        return request

    def take_update(self) -> Update | None:
        """The staged update, handed over once; ``None`` (one attribute read) when there is none."""
        if self._pending is None:
            return None
        with self._lock:
            update, self._pending = self._pending, None
        return update

    def applied(self, update: Update, *, cycle: int, t_s: float) -> None:
        """Record that the control task runs on ``update`` from ``cycle`` on."""
        self._running = update.calibration
        now = self._clock()
        for request in update.requests:
            self.change_count += len(request.changes)
            if self._on_applied is not None:
                self._on_applied(Applied(request=request, cycle=cycle, t_s=t_s, unix_time_s=now,
                                         change_count=self.change_count))
