"""Receive-side bookkeeping: which input messages are valid, and what went wrong.

``ReceiveMonitor`` is told at construction which messages its node must see (an unknown
name raises there). Each received frame goes through ``MessageCodec.decode``; the
monitor never reads a clock: the caller passes nanosecond timestamps
(``time.monotonic_ns()`` in a service, synthetic values in tests).

Rules, per message:

* **Valid** means: the last accepted (``OK``) frame is at most ``timeout_ns`` old.
  ``timeout_ns`` defaults to ``timeout_cycles`` (3) times the DBC ``GenMsgCycleTime``.
  A message never received is not valid. ``values(name)`` returns the last accepted
  values only while the message is valid, else None: values are used only while valid.
* **A rejected frame updates nothing** a consumer can see: the values, their timestamp
  and the valid flag stay as they were. It is counted by kind and recorded as the
  message's ``last_status``. A message whose frames keep being rejected goes invalid
  when its timeout expires.
* **Counter sequence.** The reference is the counter of the last frame that passed its
  CRC and range checks (accepted, repeated or skipped). A repeat (step 0) or a skip
  (step > ``max_counter_delta``, default 2 = one lost frame tolerated) is rejected; a
  skip still moves the reference, so the next in-sequence frame is accepted again,
  while a sender stuck on one counter stays rejected. When no frame has set the
  reference for longer than the timeout, the next frame re-synchronizes: its counter
  is accepted whatever it is.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from cantools.database.can import Database

from antishuffle.bus.codec import (
    DEFAULT_MAX_COUNTER_DELTA,
    DecodeResult,
    FrameStatus,
    MessageCodec,
)
from antishuffle.bus.enums import TIMEOUT_FAULT_BY_MESSAGE, FaultFlag

DEFAULT_TIMEOUT_CYCLES = 3.0
"""Default timeout of a message, in multiples of its DBC cycle time."""

_NS_PER_MS = 1_000_000

FAULT_BY_FRAME_STATUS: Mapping[FrameStatus, FaultFlag] = MappingProxyType({
    FrameStatus.WRONG_DLC: FaultFlag.DLC_ERROR,
    FrameStatus.CRC_ERROR: FaultFlag.CRC_ERROR,
    FrameStatus.COUNTER_REPEATED: FaultFlag.COUNTER_ERROR,
    FrameStatus.COUNTER_SKIPPED: FaultFlag.COUNTER_ERROR,
    FrameStatus.OUT_OF_RANGE: FaultFlag.OUT_OF_RANGE,
    FrameStatus.DECODE_ERROR: FaultFlag.DECODE_ERROR,
})
"""The ASC_Status fault bit of each kind of rejected input frame."""

_COUNTER_STATUSES = frozenset(
    {FrameStatus.OK, FrameStatus.COUNTER_REPEATED, FrameStatus.COUNTER_SKIPPED})


@dataclass(frozen=True)
class MessageStatus:
    """A read-only snapshot of one monitored message.

    Attributes:
        name: message name.
        valid: an accepted frame is at most ``timeout_ns`` old.
        values: the last accepted physical values while valid, else None.
        last_status: status of the last frame received, None before the first.
        last_valid_ns: timestamp of the last accepted frame, None before the first.
        timeout_ns: the timeout of this message.
        ok_count: accepted frames.
        error_counts: rejected frames, by status.
        timeout_count: transitions from valid to invalid by timeout.
    """

    name: str
    valid: bool
    values: Mapping[str, float] | None
    last_status: FrameStatus | None
    last_valid_ns: int | None
    timeout_ns: int
    ok_count: int
    error_counts: Mapping[FrameStatus, int]
    timeout_count: int


@dataclass(slots=True)
class _MessageState:
    name: str
    timeout_ns: int
    valid: bool = False
    values: Mapping[str, float] | None = None
    last_status: FrameStatus | None = None
    last_valid_ns: int | None = None
    counter_reference: int | None = None
    counter_reference_ns: int | None = None
    ok_count: int = 0
    error_counts: collections.Counter[FrameStatus] = field(default_factory=collections.Counter)
    timeout_count: int = 0


class ReceiveMonitor:
    """Validity, timeouts and error counters of the messages one node receives.

    Args:
        database: the strict-loaded DBC.
        message_names: the messages this node must see; unknown names raise
            ``ValueError``.
        timeout_cycles: default timeout in cycle times of each message.
        timeouts_ns: per-message timeout overrides, ns.
        max_counter_delta: largest accepted counter step (1 = no frame may be lost).

    Frames of other ids (including the node's own frames echoed by ``udp_multicast``)
    are ignored and counted in ``ignored_frame_count``. Not thread-safe: call it from
    the one thread that reads the bus.
    """

    def __init__(self, database: Database, message_names: Iterable[str], *,
                 timeout_cycles: float = DEFAULT_TIMEOUT_CYCLES,
                 timeouts_ns: Mapping[str, int] | None = None,
                 max_counter_delta: int = DEFAULT_MAX_COUNTER_DELTA) -> None:
        names = list(dict.fromkeys(message_names))
        known = {message.name: message for message in database.messages}
        overrides = dict(timeouts_ns or {})
        unknown = [name for name in names if name not in known]
        if unknown:
            raise ValueError(f"messages not in the DBC: {unknown}")
        if not names:
            raise ValueError("a ReceiveMonitor needs at least one message name")
        unwatched = sorted(set(overrides) - set(names))
        if unwatched:
            raise ValueError(f"timeouts given for messages not monitored: {unwatched}")
        if timeout_cycles <= 0:
            raise ValueError(f"timeout_cycles must be > 0, got {timeout_cycles}")

        self._codec = MessageCodec(database, max_counter_delta=max_counter_delta)
        self._states: dict[str, _MessageState] = {}
        self._states_by_frame: dict[tuple[int, bool], _MessageState] = {}
        for name in names:
            message = known[name]
            if name in overrides:
                timeout_ns = int(overrides[name])
            elif message.cycle_time:
                timeout_ns = round(timeout_cycles * message.cycle_time * _NS_PER_MS)
            else:
                raise ValueError(f"{name} has no GenMsgCycleTime; give its timeout in timeouts_ns")
            if timeout_ns <= 0:
                raise ValueError(f"timeout of {name} must be > 0 ns, got {timeout_ns}")
            state = _MessageState(name=name, timeout_ns=timeout_ns)
            self._states[name] = state
            self._states_by_frame[(message.frame_id, message.is_extended_frame)] = state
        self._ignored_frame_count = 0
        self._pending_faults = FaultFlag(0)

    # --------------------------------------------------------------- updating

    def update(self, frame_id: int, data: bytes | bytearray, timestamp_ns: int, *,
               dlc: int | None = None, is_extended_id: bool = False) -> DecodeResult:
        """Take one received frame, stamped ``timestamp_ns`` by the caller.

        Returns the decode result (``UNKNOWN_ID`` for a frame this monitor does not
        watch). Never raises for bad frame content.
        """
        state = self._states_by_frame.get((frame_id, bool(is_extended_id)))
        if state is None:
            self._ignored_frame_count += 1
            return DecodeResult(status=FrameStatus.UNKNOWN_ID, frame_id=frame_id,
                                message_name=self._codec.message_name(
                                    frame_id, is_extended_id=bool(is_extended_id)),
                                detail="not monitored")
        self._expire(state, timestamp_ns)
        reference_is_fresh = (state.counter_reference_ns is not None
                              and timestamp_ns - state.counter_reference_ns <= state.timeout_ns)
        result = self._codec.decode(
            frame_id, data, dlc=dlc, is_extended_id=is_extended_id,
            previous_counter=state.counter_reference if reference_is_fresh else None,
        )
        state.last_status = result.status
        if result.status in _COUNTER_STATUSES:
            state.counter_reference = result.counter
            state.counter_reference_ns = timestamp_ns
        if result.ok:
            state.values = result.signals
            state.last_valid_ns = timestamp_ns
            state.valid = True
            state.ok_count += 1
        else:
            state.error_counts[result.status] += 1
            self._pending_faults |= FAULT_BY_FRAME_STATUS[result.status]
        return result

    def check_timeouts(self, now_ns: int) -> tuple[str, ...]:
        """Mark invalid every message whose last accepted frame is older than its
        timeout at ``now_ns``; returns the names of all messages invalid now."""
        for state in self._states.values():
            self._expire(state, now_ns)
        return self.invalid_message_names

    def _expire(self, state: _MessageState, now_ns: int) -> None:
        if (state.valid and state.last_valid_ns is not None
                and now_ns - state.last_valid_ns > state.timeout_ns):
            state.valid = False
            state.timeout_count += 1
            self._pending_faults |= TIMEOUT_FAULT_BY_MESSAGE.get(state.name, FaultFlag(0))

    # ---------------------------------------------------------------- reading

    @property
    def message_names(self) -> tuple[str, ...]:
        return tuple(self._states)

    def values(self, message_name: str) -> Mapping[str, float] | None:
        """The last accepted physical values of ``message_name`` while it is valid,
        else None."""
        state = self._state(message_name)
        return state.values if state.valid else None

    def is_valid(self, message_name: str) -> bool:
        return self._state(message_name).valid

    def status(self, message_name: str) -> MessageStatus:
        """A snapshot of the bookkeeping of ``message_name``."""
        state = self._state(message_name)
        return MessageStatus(
            name=state.name,
            valid=state.valid,
            values=state.values if state.valid else None,
            last_status=state.last_status,
            last_valid_ns=state.last_valid_ns,
            timeout_ns=state.timeout_ns,
            ok_count=state.ok_count,
            error_counts=MappingProxyType(dict(state.error_counts)),
            timeout_count=state.timeout_count,
        )

    @property
    def all_valid(self) -> bool:
        """Every monitored message is valid: all inputs may be used."""
        return all(state.valid for state in self._states.values())

    @property
    def can_valid(self) -> bool:
        """Every monitored message is valid and its latest frame was accepted: the
        stricter "bus healthy right now" indication (a single rejected frame clears it
        until that message's next accepted frame)."""
        return all(state.valid and state.last_status is FrameStatus.OK
                   for state in self._states.values())

    @property
    def invalid_message_names(self) -> tuple[str, ...]:
        return tuple(name for name, state in self._states.items() if not state.valid)

    @property
    def ignored_frame_count(self) -> int:
        """Frames of ids this monitor does not watch."""
        return self._ignored_frame_count

    def take_fault_flags(self) -> FaultFlag:
        """The input faults seen since the previous call, for ``ASC_Status.FaultFlags``:
        the bit of each kind of rejected frame, plus the timeout bit of each input
        message that timed out or is invalid now. Clears what it returns, except the
        timeout bits of messages still invalid (they are set again on the next call)."""
        flags = self._pending_faults
        for state in self._states.values():
            if not state.valid:
                flags |= TIMEOUT_FAULT_BY_MESSAGE.get(state.name, FaultFlag(0))
        self._pending_faults = FaultFlag(0)
        return flags

    def _state(self, message_name: str) -> _MessageState:
        try:
            return self._states[message_name]
        except KeyError:
            raise KeyError(f"{message_name!r} is not monitored; "
                           f"monitored: {list(self._states)}") from None
