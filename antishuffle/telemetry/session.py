"""Open a Zenoh session that cannot leave the machine.

Whatever the configuration file says, the session built here

* has multicast scouting and gossip scouting switched off (forced after the file and the
  overrides are read), so it never announces itself or discovers anyone on the network;
* listens and connects only on loopback: every ``listen/endpoints`` and
  ``connect/endpoints`` entry (for every mode) must be an IP literal in 127.0.0.0/8 or
  ``[::1]``, or a local socket (``unixsock-stream``, ``unixpipe``).  Anything else raises
  ``TelemetryConfigError`` naming the file (or "overrides") and the key.

Zenoh's built-in defaults listen on ``tcp/[::]:0`` (every interface), so a configuration
that does not set ``listen/endpoints`` is rejected too: set it, to ``[]`` if the process
only connects.

Sessions are closed explicitly (``with open_session(...) as s:`` or ``s.close()``, safe to
call twice).  Zenoh's runtime does not survive ``fork()``: open sessions in the process that
uses them (``spawn`` start method for workers).
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import logging
import re
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import zenoh

from antishuffle.errors import ConfigError

log = logging.getLogger(__name__)

# Inserted after the file and the overrides, so nothing can switch them back on.
FORCED_SETTINGS: dict[str, Any] = {
    "scouting/multicast/enabled": False,
    "scouting/gossip/enabled": False,
}

ENDPOINT_KEYS = ("listen/endpoints", "connect/endpoints")

# Protocols that address a host and port; the host must be a loopback IP literal.
_IP_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
# Protocols that never leave the machine.
_LOCAL_PROTOCOLS = frozenset({"unixsock-stream", "unixpipe"})

# Zenoh's errors end with the place in its Rust source that raised them ("... Timeout! at
# /root/.cargo/git/checkouts/zenoh-.../orchestrator.rs:388."): of no use to a user, left out
_RUST_SOURCE = re.compile(r"\s*\(?\bat\s+\S+?\.rs:\d+(?::\d+)?\)?\.?(?=[\s\]]|$)")


def zenoh_message(exc: BaseException) -> str:
    """A Zenoh error's text as a user should see it: without Rust source paths."""
    return _RUST_SOURCE.sub("", str(exc)).strip()


SHIPPED_CONFIG_NAMES = ("peer-listen.json5", "peer-connect.json5", "client-connect.json5", "router.json5")


class TelemetryConfigError(ValueError):
    """A Zenoh configuration that is malformed or would talk beyond loopback."""


class TelemetryConnectError(RuntimeError):
    """Zenoh refused to open the session (e.g. a client found nothing to connect to, or a
    listen endpoint is taken). ``key`` is the config key at fault (``listen/endpoints`` or
    ``connect/endpoints``), ``reason`` Zenoh's message."""

    def __init__(self, message: str, *, key: str = "connect/endpoints", reason: str = "") -> None:
        super().__init__(message)
        self.key = key
        self.reason = reason or message


def shipped_config(name: str) -> Path:
    """Path of a configuration shipped in ``config/zenoh/`` (source checkout or wheel)."""
    package_dir = Path(__file__).resolve().parent.parent  # antishuffle/
    candidates = (
        package_dir.parent / "config" / "zenoh" / name,        # source checkout
        package_dir / "_data" / "config" / "zenoh" / name,     # installed wheel
    )
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f"no shipped Zenoh config {name!r}; looked at: {', '.join(map(str, candidates))}")


def endpoint_problem(endpoint: str) -> str | None:
    """Why ``endpoint`` could reach beyond this machine, or ``None`` when it is loopback-only.

    Endpoints have the form ``<protocol>/<address>[?<metadata>][#<config>]``.
    """
    if not isinstance(endpoint, str):
        return f"expected a string, got {type(endpoint).__name__}"
    protocol, sep, rest = endpoint.partition("/")
    if not sep or not rest:
        return "not of the form <protocol>/<address>"
    if protocol in _LOCAL_PROTOCOLS:
        return None
    if protocol not in _IP_PROTOCOLS:
        return f"protocol {protocol!r} is not a loopback transport (use tcp/127.0.0.1:PORT)"
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if address.startswith("["):
        host, bracket, _port = address[1:].partition("]")
        if not bracket:
            return f"malformed IPv6 address {address!r}"
    else:
        host, colon, _port = address.rpartition(":")
        if not colon:
            return f"address {address!r} has no port"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return f"host {host!r} is not an IP literal (names resolve to anything; use 127.0.0.1)"
    if ip.is_unspecified:
        return f"{host} listens on or reaches every interface"
    if not ip.is_loopback:
        return f"{host} is not a loopback address (127.0.0.0/8 or ::1)"
    return None


def _endpoint_lists(key: str, value: Any) -> list[tuple[str, Any]]:
    """(key path, list) pairs of an endpoints value: a list, or a {mode: list} mapping."""
    if isinstance(value, list):
        return [(key, value)]
    if isinstance(value, dict):
        return [(f"{key}/{mode}", v) for mode, v in value.items()]
    return [(key, value)]


def _touches(override_key: str, key: str) -> bool:
    return override_key == key or key.startswith(override_key + "/") or override_key.startswith(key + "/")


def _get(config: zenoh.Config, key: str) -> Any:
    return json.loads(config.get_json(key))


def validate_config(config: zenoh.Config, *, source: str,
                    overridden_keys: tuple[str, ...] = ()) -> None:
    """Raise ``TelemetryConfigError`` unless scouting is off and every endpoint is loopback.

    ``source`` names where the configuration came from (the file); a key touched by one of
    ``overridden_keys`` is reported as coming from the overrides.
    """
    for key, expected in FORCED_SETTINGS.items():
        if _get(config, key) != expected:
            raise TelemetryConfigError(f"{source}: {key} must be {json.dumps(expected)}")
    default = zenoh.Config()
    for key in ENDPOINT_KEYS:
        origin = "overrides" if any(_touches(k, key) for k in overridden_keys) else source
        value = _get(config, key)
        built_in = value == _get(default, key)
        for path, endpoints in _endpoint_lists(key, value):
            if not isinstance(endpoints, list):
                raise TelemetryConfigError(f"{origin}: {path}: expected a list of endpoints, got {endpoints!r}")
            for endpoint in endpoints:
                problem = endpoint_problem(endpoint)
                if problem is None:
                    continue
                hint = (f" (this is Zenoh's built-in default: set {key} explicitly, "
                        f'e.g. [] or ["tcp/127.0.0.1:7447"])') if built_in else ""
                raise TelemetryConfigError(
                    f"{origin}: {path}: endpoint {endpoint!r} is not loopback-only: {problem}{hint}")


def load_config(path: str | Path | None = None, *,
                overrides: Mapping[str, Any] | None = None) -> zenoh.Config:
    """Build a validated ``zenoh.Config`` from a JSON5 file and/or overrides.

    Parameters
    ----------
    path
        A ``.json5``/``.json``/``.yaml`` file for ``zenoh.Config.from_file``; ``None`` starts
        from Zenoh's defaults (which then need ``listen/endpoints`` in the overrides).
    overrides
        Slash-path keys to plain Python values, applied after the file with
        ``insert_json5``: ``{"connect/endpoints": ["tcp/127.0.0.1:7450"]}``.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    TelemetryConfigError
        The file or an override does not parse, or an endpoint is not loopback.
    """
    source = str(path) if path is not None else "<zenoh defaults>"
    if path is not None:
        if not Path(path).is_file():
            raise FileNotFoundError(f"Zenoh config file not found: {path}")
        try:
            config = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise TelemetryConfigError(f"{source}: {zenoh_message(exc)}") from None
    else:
        config = zenoh.Config()
    overrides = dict(overrides or {})
    for key, value in overrides.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except (zenoh.ZError, TypeError, ValueError) as exc:
            raise TelemetryConfigError(f"overrides: {key}: {zenoh_message(exc)}") from None
    for key, value in FORCED_SETTINGS.items():
        config.insert_json5(key, json.dumps(value))
    validate_config(config, source=source, overridden_keys=tuple(overrides))
    return config


@contextlib.contextmanager
def service_config_errors(path: Path, what: str) -> Iterator[None]:
    """Turn every failure to load or open the Zenoh session of ``path`` into a
    ``ConfigError`` of that file naming the fix, for a service (a user error: one line,
    exit 2); ``what`` names the endpoint (``telemetry``, ``calibration``)."""
    try:
        yield
    except FileNotFoundError:
        raise ConfigError(path, "", "Zenoh config file not found") from None
    except TelemetryConfigError as exc:
        raise ConfigError(path, "", str(exc).removeprefix(f"{path}: ")) from None
    except TelemetryConnectError as exc:
        fix = ""
        if "Address already in use" in exc.reason:  # os error 98: another process holds the port
            fix = ("; another process listens there (a second ECU or plant?): stop it, "
                   f"or give this one another port in {exc.key}")
        raise ConfigError(path, exc.key, f"cannot open the {what} endpoint: {exc.reason}{fix}") from None


class TelemetrySession:
    """An open Zenoh session (``.zenoh``) that is closed once, explicitly.

    Use as a context manager or call ``close()``; closing twice is a no-op.
    """

    def __init__(self, session: zenoh.Session, *, source: str) -> None:
        self._session = session
        self.source = source
        self._closed = False  # last: a half-built object is never "live"

    @property
    def zenoh(self) -> zenoh.Session:
        """The underlying ``zenoh.Session``; raises once closed."""
        if self._closed:
            raise RuntimeError(f"Zenoh session from {self.source} is closed")
        return self._session

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Close the session (undeclaring everything declared on it); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._session.close()

    def __enter__(self) -> TelemetrySession:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_closed", True) is False:
            warnings.warn(f"Zenoh session from {self.source} was never closed", ResourceWarning, stacklevel=1)

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"<TelemetrySession {state} from {self.source}>"


def open_session(path: str | Path | None = None, *,
                 overrides: Mapping[str, Any] | None = None) -> TelemetrySession:
    """Open a loopback-only Zenoh session (see ``load_config`` for the arguments).

    Raises ``TelemetryConfigError`` for a bad configuration and ``TelemetryConnectError``
    when Zenoh cannot open it (a client-mode session whose endpoints nobody listens on).
    """
    config = load_config(path, overrides=overrides)
    source = str(path) if path is not None else "<zenoh defaults>"
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        # a client fails on its connect endpoints; a peer or router (which keeps retrying
        # those) only on a listen endpoint it cannot bind
        key = "connect/endpoints" if _get(config, "mode") == "client" or not _get(config, "listen/endpoints") \
            else "listen/endpoints"
        reason = zenoh_message(exc)
        raise TelemetryConnectError(f"{source}: Zenoh could not open the session ({key} {_get(config, key)}): {reason}",
                                    key=key, reason=reason) from None
    log.debug("opened Zenoh session %s from %s", session.zid(), source)
    return TelemetrySession(session, source=source)
