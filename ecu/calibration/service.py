"""The Zenoh side of online calibration: reads, guarded writes, the change log.

Keys (``P`` = ``antishuffle/ecu/params``; parameter keys as in ``ecu/calibration/table.py``)::

    P/<key>        query: one reply per matching parameter, on its own key:
                   {"key", "value", "unit", "kind", "limits": [low, high], "description",
                   "writes_enabled"}; ``get P/**`` lists them all, ``get P/regimes/wet/*`` one regime
                   put:   a new value as JSON (``0.4``, ``[10, 100, 200]``); writers only
    P/batch        put:   {"changes": {"<key>": value, ...}}: validated together, applied together
    P/document     query: {"document": the live ecu.toml tree, "source", "change_count",
                   "writes_enabled"} (``antishuffle calib save`` writes it as TOML)
    P/results      published by the ECU, one sample per write:
                   {"request_id", "source", "writer", "status": "applied" | "unchanged" |
                   "rejected", "reason", "changes": [{"key", "old", "new", "unit"}], "cycle",
                   "t_s", "unix_time_s", "change_count"}
    P/changes      published by the ECU, one sample per changed parameter (the audit log):
                   {"unix_time_s", "t_s", "cycle", "key", "old", "new", "unit", "writer",
                   "source", "request_id", "change_count"}

``writer`` is the CN of the client certificate the write came in with (``WriterLinks``);
a write's optional attachment is JSON ``{"request_id": "...", "source": "..."}``: the
``request_id`` comes back in its result, ``source`` (the writer's own label, e.g. user@host,
not checked) goes into the change log next to it.  Every write that reaches the ECU gets a
result, whatever its bytes (ecu/calibration/writes.py).  Writes are puts, not queries with a payload, because Zenoh's access control
tells them apart by message type: reading (``query``) is open to every client that connects,
writing (``put`` on the parameter keys) only to the configured identity.  A put that the
access control denies is dropped by Zenoh before it reaches the ECU: it gets no result.

``cycle`` is the first ECU cycle (0-based, equal to that cycle's ``ecu/telemetry`` seq) that
ran on the new values; a write is applied at the start of the cycle after it was validated.

Threads: Zenoh's callbacks only put events into a bounded queue (no Zenoh call in a Zenoh
callback, and no wait but for room among the ``BUSY_ANSWERS_WAITING`` busy answers); one
worker thread answers queries, validates writes and publishes results and changes; the
control task only swaps a validated set in (``CalibrationExchange``) and hands the record
over.
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from antishuffle.config.loader import ConfigError
from antishuffle.telemetry.session import (
    TelemetrySession,
    load_config,
    open_session,
    service_config_errors,
    zenoh_message,
)
from ecu.calibration.checks import CalibrationError
from ecu.calibration.exchange import Applied, CalibrationExchange
from ecu.calibration.parameter_set import CalibrationSet
from ecu.calibration.table import WRITABLE_GROUPS
from ecu.calibration.writes import BATCH, MAX_LABEL, REJECTED, STAGED, Decision, decide, parse_attachment
from ecu.config import EcuSettings
from ecu.service_config import CalibrationSection

log = logging.getLogger(__name__)

PARAMS_PREFIX = "antishuffle/ecu/params"
CHANGES_KEY = f"{PARAMS_PREFIX}/changes"
RESULTS_KEY = f"{PARAMS_PREFIX}/results"
BATCH_KEY = f"{PARAMS_PREFIX}/{BATCH}"
DOCUMENT_KEY = f"{PARAMS_PREFIX}/document"

DEFAULT_CERT_DIR = Path("~/.config/antishuffle/certs")   # scripts/gen-test-certs' default
TLS_FILE_KEYS = tuple(f"transport/link/tls/{name}" for name in (
    "root_ca_certificate", "listen_private_key", "listen_certificate", "connect_private_key", "connect_certificate"))

_STOP = object()
_WAKE = object()
# The worker validates at most one write per this long: validating holds the GIL for ~1 ms
# (the schema's eigenvalue checks), and a burst must not starve the 50 Hz task of it.
WRITE_SPACING_S = 0.002
EVENT_QUEUE_SIZE = 64     # requests waiting for the worker
# Writes beyond those wait only for their "busy" answer, as (key, request_id, source) of at
# most MAX_LABEL characters each: this many are under 1 MB. Beyond, the Zenoh callback
# waits for room (the worker answers these first): the writer's link is held back, and no
# write that reached the ECU goes unanswered (a list that dropped the oldest lost them).
BUSY_ANSWERS_WAITING = 1024
# A full answer (29 parameters) costs the worker ~1.5 ms of GIL: at 20 per second that is
# under 4 % of the control task's CPU, whoever asks; a person at `calib get` asks far less.
QUERY_RATE_HZ = 20.0
QUERY_BURST = 40


class CalibrationConfigError(ConfigError):
    """The calibration endpoint's Zenoh config does not give the protection writes need."""


# -- configuration ---------------------------------------------------------------------------

def tls_file_overrides(path: Path | str) -> dict[str, str]:
    """The certificate and key paths of the Zenoh config at ``path``: ``~`` expanded to the
    home directory (where scripts/gen-test-certs puts them by default), relative ones made
    absolute against the file's directory (Zenoh itself would read them against the working
    directory); raises ``ConfigError`` for a file that does not exist."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "", "Zenoh config file not found")
    try:
        config = zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise ConfigError(path, "", zenoh_message(exc)) from None
    overrides = {}
    for key in TLS_FILE_KEYS:
        value = json.loads(config.get_json(key))
        if not value:
            continue
        resolved = (path.parent / Path(value).expanduser()).resolve()
        if not resolved.is_file():
            make = "scripts/gen-test-certs" + ("" if resolved.parent == DEFAULT_CERT_DIR.expanduser().resolve()
                                               else f" {resolved.parent}")
            raise ConfigError(path, key, f"{resolved} not found (test certificates: {make})")
        overrides[key] = str(resolved)
    return overrides


def access_control(section: CalibrationSection) -> dict[str, Any]:
    """The Zenoh ``access_control`` block of the ECU's calibration session.

    Default deny.  Every client on ``section.interfaces`` may query the parameters and
    subscribe to results and changes; the ECU may declare its queryable and subscriber, reply
    and publish; only a client whose certificate CN is in ``writer_cert_common_names`` (and
    that comes in on those interfaces) may put, and only on the parameter keys and ``batch``.
    """
    writable = [f"{PARAMS_PREFIX}/{group}/**" for group in WRITABLE_GROUPS] + [BATCH_KEY]
    everything = [f"{PARAMS_PREFIX}/**"]
    acl: dict[str, Any] = {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "calibration-read-in", "permission": "allow", "flows": ["ingress"],
             "messages": ["query", "declare_subscriber"], "key_exprs": everything},
            {"id": "calibration-ecu-out", "permission": "allow", "flows": ["egress"],
             "messages": ["reply", "put", "declare_queryable", "declare_subscriber"], "key_exprs": everything},
            {"id": "calibration-write-in", "permission": "allow", "flows": ["ingress"],
             "messages": ["put"], "key_exprs": writable},
        ],
        "subjects": [{"id": "calibration-clients", "interfaces": list(section.interfaces)}],
        "policies": [{"id": "calibration-read", "rules": ["calibration-read-in", "calibration-ecu-out"],
                      "subjects": ["calibration-clients"]}],
    }
    if section.writer_cert_common_names:
        acl["subjects"].append({"id": "calibration-writer", "interfaces": list(section.interfaces),
                                "cert_common_names": list(section.writer_cert_common_names)})
        acl["policies"].append({"id": "calibration-write", "rules": ["calibration-write-in"],
                                "subjects": ["calibration-writer"]})
    return acl


def _endpoint_list(value: Any) -> list[str]:
    if isinstance(value, dict):  # per mode
        return [e for v in value.values() for e in (v or [])]
    return list(value or [])


def check_write_protection(config: zenoh.Config, source: Path) -> list[str]:
    """The listen endpoints, once checked to be mutual TLS only; raise ``CalibrationConfigError``
    otherwise (writes must never be reachable without a client certificate)."""
    def get(key: str) -> Any:
        return json.loads(config.get_json(key))

    listen = _endpoint_list(get("listen/endpoints"))
    if not listen:
        raise CalibrationConfigError(source, "listen/endpoints", "calibration writes need a tls/127.0.0.1 endpoint")
    plain = [e for e in listen if not e.startswith("tls/")]
    if plain:
        raise CalibrationConfigError(source, "listen/endpoints",
                                     f"calibration writes need TLS on every endpoint, not {plain}")
    if _endpoint_list(get("connect/endpoints")):
        raise CalibrationConfigError(source, "connect/endpoints",
                                     "the calibration session only listens: clients connect to it")
    if get("mode") not in ("peer", "router"):
        raise CalibrationConfigError(source, "mode", "the calibration session must be a peer or a router")
    if get("transport/link/tls/enable_mtls") is not True:
        raise CalibrationConfigError(source, "transport/link/tls/enable_mtls",
                                     "calibration writes need mutual TLS (the writer is known by its certificate)")
    for key in ("root_ca_certificate", "listen_certificate", "listen_private_key"):
        if not get(f"transport/link/tls/{key}"):
            raise CalibrationConfigError(source, f"transport/link/tls/{key}", "missing")
    return listen


def open_calibration_session(section: CalibrationSection, base: Path) -> tuple[TelemetrySession, list[str]]:
    """The ECU's calibration session (loopback only, scouting off, access control from
    ``section``) and its listen endpoints."""
    path = section.config_path(base)
    overrides: dict[str, Any] = dict(tls_file_overrides(path))
    with service_config_errors(path, "calibration"):
        file_acl = json.loads(zenoh.Config.from_file(str(path)).get_json("access_control/enabled"))
        if file_acl:
            raise CalibrationConfigError(path, "access_control", "built from [calibration]; remove it from the file")
        overrides["access_control"] = access_control(section)
        config = load_config(path, overrides=overrides)
        listen = _endpoint_list(json.loads(config.get_json("listen/endpoints")))
        if section.writes:
            listen = check_write_protection(config, path)
        session = open_session(path, overrides=overrides)
    return session, listen


# -- the service -----------------------------------------------------------------------------

def _encode(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class TokenBucket:
    """``rate_hz`` events per second on average, ``burst`` at once; ``take`` never blocks."""

    def __init__(self, rate_hz: float, burst: int, clock: Callable[[], float] = time.monotonic) -> None:
        self._rate = rate_hz
        self._burst = float(burst)
        self._tokens = float(burst)
        self._clock = clock
        self._last = clock()
        self._lock = threading.Lock()

    def take(self) -> bool:
        with self._lock:
            now = self._clock()
            self._tokens = min(self._burst, self._tokens + (now - self._last) * self._rate)
            self._last = now
            if self._tokens < 1.0:
                return False
            self._tokens -= 1.0
            return True


class WriterLinks:
    """Which certificate CN is behind which Zenoh session, from the session's authenticated
    links (mutual TLS: the link's auth identifier is the client certificate's CN).

    Kept from link events (a dict update in Zenoh's callback, nothing else), so a writer that
    closes its session right after its put is still named.  ``writer_of`` attributes a write:
    the CN of the link whose session the sample names as its source (``antishuffle calib``
    sets it), else the only writer connected; several writers and no source: all of them.
    """

    def __init__(self, writers: tuple[str, ...], keep_closed_s: float = 30.0) -> None:
        self._writers = set(writers)
        self._keep_closed_s = keep_closed_s
        self._links: dict[str, tuple[str, float | None]] = {}   # zid -> (CN, closed at)
        self._lock = threading.Lock()

    def on_event(self, event: zenoh.LinkEvent) -> None:  # Zenoh's thread
        cn = event.link.auth_identifier
        if not cn:
            return
        zid = str(event.link.zid)
        with self._lock:
            if event.kind == zenoh.SampleKind.PUT:
                self._links[zid] = (cn, None)
            elif zid in self._links:
                self._links[zid] = (cn, time.monotonic())

    def writer_of(self, source_zid: str | None) -> str:
        now = time.monotonic()
        with self._lock:
            for zid, (_cn, closed) in list(self._links.items()):
                if closed is not None and now - closed > self._keep_closed_s:
                    del self._links[zid]
            if source_zid is not None and source_zid in self._links:
                return self._links[source_zid][0]
            writers = sorted({cn for cn, closed in self._links.values() if cn in self._writers and closed is None})
        if len(writers) == 1:
            return writers[0]
        return f"one of {', '.join(writers)}" if writers else "unknown"


class CalibrationService:
    """Serves a running ECU's parameters on a Zenoh session and feeds validated writes to
    ``exchange`` (pass that to ``EcuService(calibration=...)``).

    Bounded everywhere, so that no client can grow the ECU's memory or take its 50 Hz task's
    CPU: at most ``EVENT_QUEUE_SIZE`` requests wait (a write beyond is answered ``rejected``,
    every one: a flood the worker cannot answer as fast is held back on its link; a query
    beyond gets no reply), queries are rate-limited (``QUERY_RATE_HZ``, bursts of
    ``QUERY_BURST``), writes are validated one per ``WRITE_SPACING_S``, and results and changes
    are published with congestion control DROP (a slow subscriber never blocks the worker).

    The session is not owned: close this service first, then the session.  ``close()`` is
    idempotent; the service is a context manager.
    """

    def __init__(self, session: TelemetrySession | zenoh.Session, initial: CalibrationSet, *,
                 writes_enabled: bool, endpoints: list[str] | None = None,
                 writers: tuple[str, ...] = (), other_writers: bool = False) -> None:
        self._zenoh = session.zenoh if isinstance(session, TelemetrySession) else session
        self._events: queue.Queue = queue.Queue(maxsize=EVENT_QUEUE_SIZE)
        self._applied: collections.deque[Applied] = collections.deque()   # from the control task
        self._busy: queue.Queue[tuple[str, str, str]] = queue.Queue(maxsize=BUSY_ANSWERS_WAITING)
        self._queries = TokenBucket(QUERY_RATE_HZ, QUERY_BURST)
        self.writes_enabled = writes_enabled          # over Zenoh
        # ``other_writers``: another front end (the XCP slave) writes through this exchange too;
        # its changes are published here like Zenoh's own
        self.exchange = CalibrationExchange(initial, writes_enabled=writes_enabled or other_writers,
                                            on_applied=self._on_applied)
        self.endpoints = list(endpoints or [])
        self.writers = tuple(writers)
        self._links = WriterLinks(self.writers)
        self.results_published = 0
        self.queries_dropped = 0      # over the rate limit or the queue full: no reply
        self.writes_refused_busy = 0  # the queue full: answered rejected
        self._closed = True
        self._declared: list[Any] = []
        self._thread = threading.Thread(target=self._work, name="calibration", daemon=True)
        try:
            json_encoding = zenoh.Encoding.APPLICATION_JSON
            drop = zenoh.CongestionControl.DROP
            self._results = self._zenoh.declare_publisher(RESULTS_KEY, encoding=json_encoding, congestion_control=drop)
            self._declared.append(self._results)
            self._changes = self._zenoh.declare_publisher(CHANGES_KEY, encoding=json_encoding, congestion_control=drop)
            self._declared.append(self._changes)
            # Callbacks run on Zenoh's threads: they only queue (no Zenoh call from in there).
            self._link_listener = self._zenoh.info.declare_link_events_listener(self._links.on_event, history=True)
            self._declared.append(self._link_listener)
            self._queryable = self._zenoh.declare_queryable(f"{PARAMS_PREFIX}/**", self._on_query)
            self._declared.append(self._queryable)
            self._subscriber = self._zenoh.declare_subscriber(
                f"{PARAMS_PREFIX}/**", self._on_put, allowed_origin=zenoh.Locality.REMOTE)
            self._declared.append(self._subscriber)
        except BaseException:
            self._undeclare()
            raise
        self._thread.start()
        self._closed = False  # last: live only once fully built

    @property
    def banner(self) -> str:
        where = ", ".join(self.endpoints) or "this session"
        if self.writes_enabled:
            return (f"CALIBRATION WRITES ENABLED on {where} for {', '.join(self.writers)} "
                    f"(mutual TLS + Zenoh access control; {PARAMS_PREFIX}/**)")
        return f"calibration read-only on {where} ({PARAMS_PREFIX}/**); writes are refused"

    # -- Zenoh's threads and the control task: queue, never block -----------------------------
    def _on_query(self, query: zenoh.Query) -> None:
        if not self._queries.take() or not self._offer(("query", query)):
            self.queries_dropped += 1   # the query ends without a reply when Zenoh drops it

    def _on_put(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        source = sample.source_info
        zid = str(source.source_id.zid) if source is not None else None
        if not self._offer(("write", str(sample.key_expr), sample.payload.to_bytes(), attachment, zid)):
            # parsed here: what waits is small whatever the attachment (up to MAX_PAYLOAD_BYTES)
            busy = (str(sample.key_expr)[:MAX_LABEL], *parse_attachment(attachment))
            while not self._closed:  # the only wait in a callback: room comes as the worker answers
                try:
                    self._busy.put(busy, timeout=0.1)
                    break
                except queue.Full:
                    continue
            self._wake()

    def _on_applied(self, record: Applied) -> None:  # the control task
        self._applied.append(record)
        self._wake()

    def _offer(self, event: tuple) -> bool:
        try:
            self._events.put_nowait(event)
        except queue.Full:
            return False
        return True

    def _wake(self) -> None:
        with contextlib.suppress(queue.Full):   # full: the worker is awake anyway
            self._events.put_nowait(_WAKE)

    # -- the worker thread -----------------------------------------------------------------
    def _work(self) -> None:
        while True:
            event = self._events.get()
            # results of applied writes first: they are what a writer is waiting for
            while self._applied:
                self._guarded("applied", self._publish_applied, self._applied.popleft())
            while True:
                try:
                    busy = self._busy.get_nowait()
                except queue.Empty:
                    break
                self._guarded("busy", self._refuse_busy, *busy)
            if event is _STOP:
                return
            if event is _WAKE:
                continue
            if event[0] == "query":
                self._guarded("query", self._answer, event[1])
            else:
                self._guarded("write", self._write, *event[1:])
                time.sleep(WRITE_SPACING_S)  # releases the GIL: the control task goes first

    def _guarded(self, what: str, handler: Callable[..., None], *args: Any) -> None:
        try:
            handler(*args)
        except Exception as exc:  # noqa: BLE001 - one bad request must not end the service
            log.warning("calibration: %s failed: %s: %s", what, type(exc).__name__, str(exc)[:200])

    def _answer(self, query: zenoh.Query) -> None:
        try:
            key = str(query.key_expr)
            if query.payload is not None:
                query.reply_err(_encode({"error": "a write is a put on the parameter's key, not a query"}))
                return
            running = self.exchange.running
            writes = self.writes_enabled
            if key == DOCUMENT_KEY:
                query.reply(DOCUMENT_KEY, _encode({
                    "document": running.document, "source": str(Path(running.settings.source).resolve()),
                    "change_count": self.exchange.change_count, "writes_enabled": writes}))
                return
            asked = zenoh.KeyExpr(key)
            matched = 0
            for param_key, param in running.parameters.items():
                full = f"{PARAMS_PREFIX}/{param_key}"
                if asked.intersects(zenoh.KeyExpr(full)):
                    answer = param.describe(running.value(param_key))
                    answer["writes_enabled"] = writes
                    query.reply(full, _encode(answer))
                    matched += 1
            if not matched:
                query.reply_err(_encode({"error": f"no calibratable parameter matches {key}"}))
        finally:
            query.drop()  # the final reply: the client's get ends now, not at its timeout

    @staticmethod
    def _relative(key: str) -> str:
        return key[len(PARAMS_PREFIX) + 1:] if key.startswith(PARAMS_PREFIX + "/") else key

    def _write(self, key: str, payload: bytes, attachment: bytes | None, source_zid: str | None) -> None:
        if key in (CHANGES_KEY, RESULTS_KEY, DOCUMENT_KEY):
            return  # not writable; the access control already refuses these to everybody
        writer = self._links.writer_of(source_zid)
        if not self.writes_enabled:   # the exchange may take XCP's writes; this front end's are off
            request_id, source = parse_attachment(attachment)
            decision = Decision(REJECTED, request_id, source, writer, reason="calibration writes are disabled in "
                                "this ECU's config ([calibration] writes = false)")
        else:
            decision = decide(self.exchange, self._relative(key), payload, attachment, writer=writer)
        if decision.status == REJECTED:
            log.info("calibration write %s from %s (%s) rejected: %s", decision.request_id, decision.writer,
                     decision.source, decision.reason)
        if decision.status != STAGED:   # a staged write's result follows once applied
            self._publish_result(self._result(decision.request_id, decision.source, decision.writer, decision.status,
                                              decision.reason or "the values are the ones in force"))

    def _refuse_busy(self, key: str, request_id: str, source: str) -> None:
        self.writes_refused_busy += 1
        self._publish_result(self._result(request_id, source, self._links.writer_of(None), REJECTED,
                                          f"{self._relative(key)}: the ECU is busy ({EVENT_QUEUE_SIZE} calibration "
                                          "requests waiting); write again"))

    def _result(self, request_id: str, source: str, writer: str, status: str, reason: str | None) -> dict[str, Any]:
        return {"request_id": request_id, "source": source, "writer": writer, "status": status, "reason": reason,
                "changes": [], "cycle": None, "t_s": None, "unix_time_s": None,
                "change_count": self.exchange.change_count}

    def _publish_applied(self, record: Applied) -> None:
        request = record.request
        first_count = record.change_count - len(request.changes)
        for index, change in enumerate(request.changes, start=1):
            log.info("calibration: %s %r -> %r by %s (%s, cycle %d)", change.key, change.old, change.new,
                     request.writer, request.source, record.cycle)
            self._changes.put(_encode({
                "unix_time_s": record.unix_time_s, "t_s": record.t_s, "cycle": record.cycle,
                **change.as_dict(), "writer": request.writer, "source": request.source,
                "request_id": request.request_id, "change_count": first_count + index}))
        self._publish_result({"request_id": request.request_id, "source": request.source, "writer": request.writer,
                              "status": "applied", "reason": None, "changes": [c.as_dict() for c in request.changes],
                              "cycle": record.cycle, "t_s": record.t_s, "unix_time_s": record.unix_time_s,
                              "change_count": record.change_count})

    def _publish_result(self, result: dict[str, Any]) -> None:
        self._results.put(_encode(result))
        self.results_published += 1

    # -- lifetime --------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    def _undeclare(self) -> None:
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except zenoh.ZError as exc:  # the session was closed first
                log.debug("undeclaring calibration entity: %s", exc)
        self._declared.clear()

    def close(self) -> None:
        """Stop answering, finish the worker, undeclare everything; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        for entity in (self._subscriber, self._queryable):  # no new events from here on
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
            self._declared.remove(entity)
        self._events.put(_STOP)
        self._thread.join(timeout=5.0)
        self._undeclare()

    def __enter__(self) -> CalibrationService:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def enter_calibration(stack: contextlib.ExitStack, section: CalibrationSection, base: Path,
                      settings: EcuSettings, *, other_writers: bool = False) -> CalibrationService | None:
    """The calibration service of ``[calibration]`` (``None`` when not enabled), closed with
    ``stack`` before its session; ``other_writers``: the XCP slave writes through it too."""
    if not section.enabled:
        return None
    initial = CalibrationSet.from_settings(settings)
    session, endpoints = open_calibration_session(section, base)
    stack.callback(session.close)
    service = CalibrationService(session, initial, writes_enabled=section.writes, endpoints=endpoints,
                                 writers=section.writer_cert_common_names, other_writers=other_writers)
    stack.callback(service.close)
    return service


__all__ = ["BATCH_KEY", "CHANGES_KEY", "CalibrationConfigError", "CalibrationService", "DOCUMENT_KEY",
           "PARAMS_PREFIX", "RESULTS_KEY", "access_control", "check_write_protection", "enter_calibration",
           "open_calibration_session", "tls_file_overrides"]
