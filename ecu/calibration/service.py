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
                   {"request_id", "source", "status": "applied" | "unchanged" | "rejected",
                   "reason", "changes": [{"key", "old", "new", "unit"}], "cycle", "t_s",
                   "unix_time_s", "change_count"}
    P/changes      published by the ECU, one sample per changed parameter:
                   {"unix_time_s", "t_s", "cycle", "key", "old", "new", "unit", "source",
                   "request_id", "change_count"}

A write's optional attachment is JSON ``{"request_id": "...", "source": "..."}``: the
``request_id`` comes back in its result, ``source`` (a free label, e.g. user@host) goes into
the change log.  Writes are puts, not queries with a payload, because Zenoh's access control
tells them apart by message type: reading (``query``) is open to every client that connects,
writing (``put`` on the parameter keys) only to the configured identity.  A put that the
access control denies is dropped by Zenoh before it reaches the ECU: it gets no result.

``cycle`` is the first ECU cycle (0-based, equal to that cycle's ``ecu/telemetry`` seq) that
ran on the new values; a write is applied at the start of the cycle after it was validated.

Threads: Zenoh's callbacks only put events into a queue (no Zenoh call in a Zenoh callback);
one worker thread answers queries, validates writes and publishes results and changes; the
control task only swaps a validated set in (``CalibrationExchange``) and queues the record.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import zenoh

from antishuffle.config.loader import ConfigError
from antishuffle.telemetry.session import (
    TelemetryConfigError,
    TelemetryConnectError,
    TelemetrySession,
    load_config,
    open_session,
)
from ecu.calibration.checks import CalibrationError
from ecu.calibration.exchange import Applied, CalibrationExchange
from ecu.calibration.parameter_set import CalibrationSet
from ecu.calibration.table import WRITABLE_GROUPS
from ecu.config import EcuSettings
from ecu.service_config import CalibrationSection

log = logging.getLogger(__name__)

PARAMS_PREFIX = "antishuffle/ecu/params"
CHANGES_KEY = f"{PARAMS_PREFIX}/changes"
RESULTS_KEY = f"{PARAMS_PREFIX}/results"
BATCH_KEY = f"{PARAMS_PREFIX}/batch"
DOCUMENT_KEY = f"{PARAMS_PREFIX}/document"

TLS_FILE_KEYS = tuple(f"transport/link/tls/{name}" for name in (
    "root_ca_certificate", "listen_private_key", "listen_certificate", "connect_private_key", "connect_certificate"))

_MAX_LABEL = 200
_STOP = object()
# The worker validates at most one write per this long: validating holds the GIL for ~1 ms
# (the schema's eigenvalue checks), and a burst must not starve the 50 Hz task of it.
WRITE_SPACING_S = 0.002


class CalibrationConfigError(ConfigError):
    """The calibration endpoint's Zenoh config does not give the protection writes need."""


# -- configuration ---------------------------------------------------------------------------

def tls_file_overrides(path: Path | str) -> dict[str, str]:
    """The certificate and key paths of the Zenoh config at ``path``, relative ones made
    absolute against the file's directory (Zenoh itself would read them against the working
    directory); raises ``ConfigError`` for a file that does not exist."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "", "Zenoh config file not found")
    try:
        config = zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise ConfigError(path, "", str(exc)) from None
    overrides = {}
    for key in TLS_FILE_KEYS:
        value = json.loads(config.get_json(key))
        if not value:
            continue
        resolved = (path.parent / value).resolve()
        if not resolved.is_file():
            raise ConfigError(path, key, f"{resolved} not found (test certificates: scripts/gen-test-certs "
                                         f"{resolved.parent})")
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
    try:
        file_acl = json.loads(zenoh.Config.from_file(str(path)).get_json("access_control/enabled"))
        if file_acl:
            raise CalibrationConfigError(path, "access_control", "built from [calibration]; remove it from the file")
        overrides["access_control"] = access_control(section)
        config = load_config(path, overrides=overrides)
        listen = _endpoint_list(json.loads(config.get_json("listen/endpoints")))
        if section.writes:
            listen = check_write_protection(config, path)
        session = open_session(path, overrides=overrides)
    except TelemetryConfigError as exc:
        raise ConfigError(path, "", str(exc)) from None
    except TelemetryConnectError as exc:
        raise ConfigError(path, "listen/endpoints", f"cannot open the calibration endpoint: {exc}") from None
    return session, listen


# -- the service -----------------------------------------------------------------------------

def _strict_json(data: bytes) -> Any:
    def no_constant(name: str) -> Any:
        raise ValueError(f"{name} is not a JSON number")

    return json.loads(data.decode("utf-8"), parse_constant=no_constant)


def _encode(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class CalibrationService:
    """Serves a running ECU's parameters on a Zenoh session and feeds validated writes to
    ``exchange`` (pass that to ``EcuService(calibration=...)``).

    The session is not owned: close this service first, then the session.  ``close()`` is
    idempotent; the service is a context manager.
    """

    def __init__(self, session: TelemetrySession | zenoh.Session, initial: CalibrationSet, *,
                 writes_enabled: bool, endpoints: list[str] | None = None,
                 writers: tuple[str, ...] = (), other_writers: bool = False) -> None:
        self._zenoh = session.zenoh if isinstance(session, TelemetrySession) else session
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self.writes_enabled = writes_enabled          # over Zenoh
        # ``other_writers``: another front end (the XCP slave) writes through this exchange too;
        # its changes are published here like Zenoh's own
        self.exchange = CalibrationExchange(initial, writes_enabled=writes_enabled or other_writers,
                                            on_applied=lambda record: self._events.put(("applied", record)))
        self.endpoints = list(endpoints or [])
        self.writers = tuple(writers)
        self.results_published = 0
        self._closed = True
        self._declared: list[Any] = []
        self._thread = threading.Thread(target=self._work, name="calibration", daemon=True)
        try:
            json_encoding = zenoh.Encoding.APPLICATION_JSON
            self._results = self._zenoh.declare_publisher(RESULTS_KEY, encoding=json_encoding,
                                                          congestion_control=zenoh.CongestionControl.BLOCK)
            self._declared.append(self._results)
            self._changes = self._zenoh.declare_publisher(CHANGES_KEY, encoding=json_encoding,
                                                          congestion_control=zenoh.CongestionControl.BLOCK)
            self._declared.append(self._changes)
            # Callbacks run on Zenoh's threads: they only queue (no Zenoh call from in there).
            self._queryable = self._zenoh.declare_queryable(
                f"{PARAMS_PREFIX}/**", lambda query: self._events.put(("query", query)))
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

    # -- Zenoh's threads -------------------------------------------------------------------
    def _on_put(self, sample: zenoh.Sample) -> None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        self._events.put(("write", str(sample.key_expr), sample.payload.to_bytes(), attachment))

    # -- the worker thread -----------------------------------------------------------------
    def _work(self) -> None:
        while True:
            event = self._events.get()
            if event is _STOP:
                return
            try:
                kind = event[0]
                if kind == "query":
                    self._answer(event[1])
                elif kind == "write":
                    self._write(*event[1:])
                    time.sleep(WRITE_SPACING_S)  # releases the GIL: the control task goes first
                elif kind == "applied":
                    self._publish_applied(event[1])
            except Exception:  # noqa: BLE001 - one bad request must not end the service
                log.exception("calibration: %s failed", event[0])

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

    def _write(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        request_id, source = uuid.uuid4().hex, "unknown"
        if attachment:
            with contextlib.suppress(ValueError, UnicodeDecodeError, AttributeError):
                meta = _strict_json(attachment)
                request_id = str(meta.get("request_id") or request_id)[:_MAX_LABEL]
                source = str(meta.get("source") or source)[:_MAX_LABEL]
        relative = key[len(PARAMS_PREFIX) + 1:] if key.startswith(PARAMS_PREFIX + "/") else key
        if key in (CHANGES_KEY, RESULTS_KEY, DOCUMENT_KEY):
            return  # not writable; the access control already refuses these to everybody
        try:
            try:
                value = _strict_json(payload)
            except (ValueError, UnicodeDecodeError) as exc:
                raise CalibrationError(relative, f"the payload is not JSON: {exc}") from None
            if key == BATCH_KEY:
                if not isinstance(value, dict) or not isinstance(value.get("changes"), dict):
                    raise CalibrationError("batch", 'expected {"changes": {"<key>": value, ...}}')
                changes = value["changes"]
            else:
                changes = {relative: value}
            if not self.writes_enabled:
                raise CalibrationError("", "calibration writes are disabled in this ECU's config "
                                           "([calibration] writes = false)")
            request = self.exchange.submit(changes, source=source, request_id=request_id)
        except CalibrationError as exc:
            log.info("calibration write %s from %s rejected: %s", request_id, source, exc)
            self._publish_result({"request_id": request_id, "source": source, "status": "rejected",
                                  "reason": str(exc), "changes": [], "cycle": None, "t_s": None,
                                  "unix_time_s": None, "change_count": self.exchange.change_count})
            return
        if not request.changes:
            self._publish_result({"request_id": request_id, "source": source, "status": "unchanged",
                                  "reason": "the values are the ones in force", "changes": [], "cycle": None,
                                  "t_s": None, "unix_time_s": None, "change_count": self.exchange.change_count})
        # else: the result follows once the control task has applied it (_publish_applied)

    def _publish_applied(self, record: Applied) -> None:
        request = record.request
        first_count = record.change_count - len(request.changes)
        for index, change in enumerate(request.changes, start=1):
            log.info("calibration: %s %r -> %r (%s, cycle %d)", change.key, change.old, change.new,
                     request.source, record.cycle)
            self._changes.put(_encode({
                "unix_time_s": record.unix_time_s, "t_s": record.t_s, "cycle": record.cycle,
                **change.as_dict(), "source": request.source, "request_id": request.request_id,
                "change_count": first_count + index}))
        self._publish_result({"request_id": request.request_id, "source": request.source, "status": "applied",
                              "reason": None, "changes": [c.as_dict() for c in request.changes],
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
