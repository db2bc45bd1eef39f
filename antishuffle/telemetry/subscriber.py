"""Receiving telemetry: subscribe, queue, and hand samples to a recorder or a printer.

Zenoh runs subscriber callbacks on its own threads, and calling Zenoh from inside one can
deadlock.  So the callback only decodes the sample and hands it on (``SampleQueue`` puts it
in a bounded queue without waiting); the main thread takes samples off the queue
(``receive_loop``) and does all I/O::

    samples = SampleQueue()
    subscriber = subscribe(session, "antishuffle/**", samples)
    try:
        with JsonLinesRecorder("run.jsonl") as recorder:
            receive_loop(samples, [recorder], stop=stop, duration_s=10.0)
    finally:
        subscriber.undeclare()
"""

from __future__ import annotations

import json
import logging
import math
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import zenoh

from antishuffle.telemetry.session import TelemetrySession

log = logging.getLogger(__name__)

DEFAULT_QUEUE_SIZE = 10_000  # 60 s of the three 50 Hz streams
_POLL_S = 0.1                # how often receive_loop looks at its stop conditions
# The schema nests two levels (an object of string arrays); a payload nested ~990 deep
# decodes, but json.dumps of it fails a few frames deeper in a recorder (RecursionError).
MAX_NESTING_DEPTH = 32


@dataclass(frozen=True, slots=True)
class ReceivedSample:
    """One received sample: its key, the decoded JSON (``None`` if it did not decode)."""

    key: str
    data: Any
    received_unix_s: float             # wall clock at reception, for the record
    error: str | None = None           # why ``data`` is None
    raw: bytes | None = None           # the payload, kept only when it did not decode


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON (RFC 8259 has no non-finite numbers; the schema sends null)")


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text[:40]} is out of the range of a double")
    return value


def _double_sized(text: str) -> int:
    value = int(text)
    try:
        float(value)  # every reader takes a number as a double (the view plots float(value))
    except OverflowError:
        raise ValueError(f"{text[:40]}... is out of the range of a double") from None
    return value


def _depth(value: Any) -> int:
    """How deep lists and objects nest in ``value`` (a scalar: 0); without recursion."""
    deepest, pending = 0, [(value, 0)]
    while pending:
        item, depth = pending.pop()
        if isinstance(item, (list, dict)):
            deepest = max(deepest, depth + 1)
            pending.extend((child, depth + 1) for child in (item.values() if isinstance(item, dict) else item))
    return deepest


def decode_json(raw: bytes) -> Any:
    """``raw`` as strict JSON: NaN, Infinity and numbers beyond a double (1e400, 10**400) are refused
    like any other bad payload, so that whatever is decoded can be written back as JSON
    that every reader accepts (``allow_nan=False``); so is nesting deeper than
    ``MAX_NESTING_DEPTH``, which a recorder's ``json.dumps`` could not write back.
    Raises ``ValueError`` (``UnicodeDecodeError`` for bad UTF-8)."""
    try:
        value = json.loads(raw, parse_constant=_no_constant, parse_float=_finite, parse_int=_double_sized)
    except RecursionError:  # '[' * 5000: the C decoder recurses per level
        raise ValueError(f"nested deeper than {MAX_NESTING_DEPTH} levels") from None
    if _depth(value) > MAX_NESTING_DEPTH:
        raise ValueError(f"nested deeper than {MAX_NESTING_DEPTH} levels")
    return value


def decode_sample(sample: zenoh.Sample) -> ReceivedSample:
    """Decode a Zenoh sample's JSON payload (``decode_json``); never raises for a bad
    payload: one that is not strict JSON keeps its bytes in ``raw``."""
    key = str(sample.key_expr)
    received = time.time()
    raw = sample.payload.to_bytes()
    try:
        return ReceivedSample(key, decode_json(raw), received)
    except ValueError as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        return ReceivedSample(key, None, received, error=f"{type(exc).__name__}: {exc}", raw=raw)


def subscribe(session: TelemetrySession | zenoh.Session, key_expr: str,
              callback: Callable[[ReceivedSample], None]) -> zenoh.Subscriber:
    """Declare a subscriber that calls ``callback(ReceivedSample)`` on Zenoh's thread.

    ``callback`` must be quick and must not call Zenoh (pass a ``SampleQueue``); an
    exception it raises is logged and the subscription goes on.  The caller undeclares the
    returned subscriber (or closes the session).
    """
    zsession = session.zenoh if isinstance(session, TelemetrySession) else session

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            callback(decode_sample(sample))
        except Exception:  # noqa: BLE001 - an exception must not escape into Zenoh's thread
            log.exception("telemetry callback failed on %s", sample.key_expr)

    return zsession.declare_subscriber(key_expr, on_sample)


class SampleQueue:
    """A bounded queue to use as the ``subscribe`` callback; never waits when full.

    When full, the new sample is dropped and counted in ``dropped`` (the receiver is
    behind; the oldest samples are the ones it is about to write).
    """

    def __init__(self, maxsize: int = DEFAULT_QUEUE_SIZE) -> None:
        self._queue: queue.Queue[ReceivedSample] = queue.Queue(maxsize)
        self.dropped = 0

    def __call__(self, sample: ReceivedSample) -> None:
        try:
            self._queue.put_nowait(sample)
        except queue.Full:
            self.dropped += 1

    def get(self, timeout_s: float | None = None) -> ReceivedSample | None:
        """The next sample, or ``None`` after ``timeout_s`` without one."""
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def __len__(self) -> int:
        return self._queue.qsize()


class JsonLinesRecorder:
    """Writes each sample as one JSON line, flushed at once; closes once, on every exit path.

    Line format::

        {"key": "antishuffle/ecu/status", "received_unix_s": 1718000000.123, "data": {...}}

    and for a payload that did not decode, ``"data": null`` plus ``"error"`` and ``"raw"``
    (the payload as text, undecodable bytes replaced).
    """

    def __init__(self, path: str | Path, *, append: bool = False) -> None:
        self.path = Path(path)
        self.count = 0
        self._file: IO[str] | None = None
        self._file = open(self.path, "a" if append else "w", encoding="utf-8")  # noqa: SIM115

    def write(self, sample: ReceivedSample) -> None:
        if self._file is None:
            raise ValueError(f"recorder {self.path} is closed")
        record: dict[str, Any] = {"key": sample.key, "received_unix_s": sample.received_unix_s,
                                  "data": sample.data}
        if sample.error is not None:
            record["error"] = sample.error
            record["raw"] = (sample.raw or b"").decode("utf-8", errors="replace")
        # strict JSON: decode_json let no non-finite number in, and this would refuse one
        self._file.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        self._file.flush()
        self.count += 1

    __call__ = write

    @property
    def closed(self) -> bool:
        return self._file is None

    def close(self) -> None:
        """Flush and close the file; safe to call twice."""
        f, self._file = self._file, None
        if f is not None:
            f.close()

    def __enter__(self) -> JsonLinesRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _format_value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, dict)):
        return json.dumps(value, separators=(",", ":"))
    if value is None:
        return "null"
    return str(value)


class SamplePrinter:
    """Prints one line per sample: ``key seq=.. t_s=.. field=value ...``.

    ``fields`` limits the printed fields (the header is always printed).  The output
    stream is looked up at each call when not given, so ``sys.stdout`` redirection works.
    """

    def __init__(self, stream: IO[str] | None = None, *, fields: Iterable[str] | None = None) -> None:
        self._stream = stream
        self.fields = tuple(fields) if fields is not None else None
        self.count = 0

    def format(self, sample: ReceivedSample) -> str:
        if sample.error is not None or not isinstance(sample.data, dict):
            return f"{sample.key} !! {sample.error or 'payload is not a JSON object'}"
        data = sample.data
        parts = [sample.key, f"seq={_format_value(data.get('seq'))}", f"t_s={_format_value(data.get('t_s'))}"]
        names = self.fields if self.fields is not None else [n for n in data if n not in ("schema", "seq", "t_s")]
        parts += [f"{name}={_format_value(data.get(name))}" for name in names]
        return " ".join(parts)

    def write(self, sample: ReceivedSample) -> None:
        stream = self._stream if self._stream is not None else sys.stdout
        print(self.format(sample), file=stream, flush=True)
        self.count += 1

    __call__ = write


def receive_loop(samples: SampleQueue, handlers: Iterable[Callable[[ReceivedSample], None]], *,
                 stop: threading.Event | None = None, duration_s: float | None = None,
                 count: int | None = None, clock: Callable[[], float] = time.monotonic) -> int:
    """Hand queued samples to every handler until stopped; returns how many were handled.

    Ends when ``stop`` is set, ``duration_s`` has passed on ``clock`` (monotonic), or
    ``count`` samples were handled, whichever comes first.  Runs in the caller's thread.
    """
    handlers = tuple(handlers)
    deadline = None if duration_s is None else clock() + duration_s
    handled = 0
    while count is None or handled < count:
        if stop is not None and stop.is_set():
            break
        timeout_s = _POLL_S
        if deadline is not None:
            remaining = deadline - clock()
            if remaining <= 0.0:
                break
            timeout_s = min(timeout_s, remaining)
        sample = samples.get(timeout_s)
        if sample is None:
            continue
        for handler in handlers:
            handler(sample)
        handled += 1
    return handled
