"""Telemetry publishing for the ECU's 20 ms task: never blocks, never raises on Zenoh errors.

``TelemetryPublisher`` declares one Zenoh publisher per stream once, at construction, with
congestion control ``DROP`` and ``express=True``: a sample that cannot be queued is dropped
rather than waited for (the shipped configs also set ``wait_before_drop`` to 0 and give
the data queue room for a step's burst, see
``config/zenoh/``).  A ``put`` that raises is counted in ``stats`` and the task goes on.

``NullPublisher`` (sink.py) has the same interface and does nothing: use it when telemetry is off.

Neither is thread-safe: publish from one thread (the control task).

    with open_session(shipped_config("peer-listen.json5")) as session, \\
            TelemetryPublisher(session) as telemetry:
        ...
        telemetry.publish_telemetry(t_s, {"engine_speed_rad_s": x1, ...})
"""

from __future__ import annotations

import enum
import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from antishuffle.telemetry.schema import (
    DEFAULT_KEY_PREFIX,
    SCHEMA_VERSION,
    STREAMS,
    check_key_prefix,
    validate_sample,
)
from antishuffle.telemetry.session import TelemetrySession
from antishuffle.telemetry.sink import SinkBase

log = logging.getLogger(__name__)

_SEPARATORS = (",", ":")


@dataclass(slots=True)
class PublishStats:
    """Counters of one stream (or, summed, of a publisher)."""

    attempts: int = 0    # publish calls; equals the next seq
    published: int = 0   # handed to Zenoh without error (Zenoh may still drop it: DROP)
    errors: int = 0      # encoding failed or Zenoh raised; the sample is lost
    last_error: str | None = None


def _json_default(obj: Any) -> Any:
    """Encode what ``json`` does not know: numpy scalars and arrays, enums."""
    if isinstance(obj, enum.Enum):
        return obj.value if isinstance(obj.value, (str, int, float, bool)) else obj.name
    item = getattr(obj, "tolist", None) or getattr(obj, "item", None)
    if item is not None:
        return item()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _finite_or_null(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple):
        return [_finite_or_null(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite_or_null(v) for k, v in value.items()}
    return value


def encode_payload(payload: Mapping[str, Any]) -> bytes:
    """Compact UTF-8 JSON; non-finite floats (which JSON cannot carry) become ``null``."""
    try:
        text = json.dumps(payload, separators=_SEPARATORS, allow_nan=False, default=_json_default)
    except ValueError:  # NaN or infinity somewhere: the slow path, only then
        plain = json.loads(json.dumps(payload, default=_json_default))
        text = json.dumps(_finite_or_null(plain), separators=_SEPARATORS, allow_nan=False)
    return text.encode()


class _Slot:
    __slots__ = ("stream", "key", "publisher", "stats")

    def __init__(self, stream: str, key: str, publisher: zenoh.Publisher) -> None:
        self.stream = stream
        self.key = key
        self.publisher = publisher
        self.stats = PublishStats()


class TelemetryPublisher(SinkBase):
    """Publishes the telemetry streams on one session, without ever waiting.

    Parameters
    ----------
    session
        A ``TelemetrySession`` or a ``zenoh.Session``; not owned (close it yourself, after
        this publisher).
    key_prefix
        Keys are ``<key_prefix>/ecu/telemetry``, ``.../ecu/status``, ``.../plant/truth``.
    streams
        Stream names to declare (default: all three); publishing another one raises.
    strict
        Check every sample against the schema and raise ``ValueError`` on a mismatch.  For
        tests and development, not for the control task (it costs a schema walk per call).
    """

    def __init__(self, session: TelemetrySession | zenoh.Session, *,
                 key_prefix: str = DEFAULT_KEY_PREFIX,
                 streams: tuple[str, ...] = tuple(STREAMS),
                 strict: bool = False) -> None:
        zsession = session.zenoh if isinstance(session, TelemetrySession) else session
        self.key_prefix = check_key_prefix(key_prefix)
        self.strict = strict
        self._closed = True
        self._slots: dict[str, _Slot] = {}
        unknown = [s for s in streams if s not in STREAMS]
        if unknown:
            raise ValueError(f"unknown telemetry streams {unknown}; known: {list(STREAMS)}")
        try:
            for name in streams:
                key = STREAMS[name].key(key_prefix)
                publisher = zsession.declare_publisher(
                    key,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.DROP,
                    express=True,
                )
                self._slots[name] = _Slot(name, key, publisher)
        except BaseException:
            self._undeclare_all()
            raise
        self._closed = False  # last: live only once fully built

    # -- publishing ----------------------------------------------------------------------

    def publish(self, stream: str, t_s: float, fields: Mapping[str, Any]) -> bool:
        """Publish one sample on ``stream`` (``"ecu/telemetry"``, ...) without waiting.

        ``fields`` are the stream's fields other than the header; ``schema``, ``t_s`` and
        ``seq`` are filled in here.  Returns ``True`` when the sample was handed to Zenoh,
        ``False`` when it was lost (closed publisher, encoding error, Zenoh error: counted
        in ``stats``).  Raises only for a stream that was not declared, or in strict mode.
        """
        slot = self._slots.get(stream)
        if slot is None:
            raise ValueError(f"stream {stream!r} is not declared on this publisher; declared: {list(self._slots)}")
        stats = slot.stats
        seq = stats.attempts
        stats.attempts = seq + 1
        if self._closed:
            return False
        payload = {"schema": SCHEMA_VERSION, "t_s": t_s, "seq": seq}
        payload.update(fields)
        if len(payload) != len(fields) + 3:  # a field tried to set a header value
            payload.update(schema=SCHEMA_VERSION, t_s=t_s, seq=seq)
        try:
            data = encode_payload(payload)
        except (TypeError, ValueError) as exc:  # an unencodable field value
            self._count_error(slot, seq, exc)
            return False
        if self.strict:
            problems = validate_sample(stream, json.loads(data))  # what a receiver will see
            if problems:
                raise ValueError(f"{slot.key}: sample does not match the schema: {'; '.join(problems)}")
        try:
            slot.publisher.put(data)
        except Exception as exc:  # noqa: BLE001 - telemetry must never stop the control task
            self._count_error(slot, seq, exc)
            return False
        stats.published += 1
        return True

    @staticmethod
    def _count_error(slot: _Slot, seq: int, exc: Exception) -> None:
        stats = slot.stats
        stats.errors += 1
        stats.last_error = f"{type(exc).__name__}: {exc}"
        # Warn once per stream; a dead link would otherwise log 50 lines a second.
        level = logging.WARNING if stats.errors == 1 else logging.DEBUG
        log.log(level, "telemetry %s: sample %d lost (%d so far): %s", slot.key, seq, stats.errors, stats.last_error)

    # -- inspection ----------------------------------------------------------------------

    @property
    def keys(self) -> dict[str, str]:
        """Stream name -> key expression."""
        return {name: slot.key for name, slot in self._slots.items()}

    @property
    def stats(self) -> dict[str, PublishStats]:
        """Stream name -> its counters (live objects, not copies)."""
        return {name: slot.stats for name, slot in self._slots.items()}

    @property
    def error_count(self) -> int:
        return sum(slot.stats.errors for slot in self._slots.values())

    def has_subscribers(self, stream: str) -> bool:
        """Whether Zenoh knows of a subscriber matching ``stream``'s key (not for the hot path)."""
        if self._closed:
            return False
        try:
            return bool(self._slots[stream].publisher.matching_status.matching)
        except zenoh.ZError:
            return False

    # -- lifetime ------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return self._closed

    def _undeclare_all(self) -> None:
        for slot in self._slots.values():
            try:
                slot.publisher.undeclare()
            except zenoh.ZError as exc:  # the session was closed first: already undeclared
                log.debug("undeclaring %s: %s", slot.key, exc)

    def close(self) -> None:
        """Undeclare the publishers (the session stays open); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._undeclare_all()

    def __enter__(self) -> TelemetryPublisher:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
