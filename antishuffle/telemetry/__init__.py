"""Telemetry over Eclipse Zenoh, loopback only.

    schema.py      the contract: keys, payload fields (name, type, unit), validate_sample,
                   render_markdown (no Zenoh import)
    session.py     open_session(path, overrides=...): scouting forced off, endpoints must be loopback
    sink.py        the TelemetrySink protocol; NullPublisher (off), RecordingSink (keeps samples)
    publisher.py   TelemetryPublisher (DROP, express, never waits): the Zenoh sink
    subscriber.py  subscribe, SampleQueue, JsonLinesRecorder, SamplePrinter, receive_loop
    mcap_recorder.py  McapRecorder: samples as MCAP with JSON Schemas (Foxglove, PlotJuggler)

Configurations live in config/zenoh/.  The names below are imported lazily (on first use), so
that a module that needs only the schema or a sink (the README generator, a service with
telemetry off) loads neither Zenoh nor the session code.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "SCHEMA_VERSION": "schema",
    "STREAMS": "schema",
    "validate_sample": "schema",
    "render_markdown": "schema",
    "TelemetryConfigError": "session",
    "TelemetryConnectError": "session",
    "TelemetrySession": "session",
    "load_config": "session",
    "open_session": "session",
    "shipped_config": "session",
    "NullPublisher": "sink",
    "RecordingSink": "sink",
    "TelemetrySink": "sink",
    "TelemetryPublisher": "publisher",
    "JsonLinesRecorder": "subscriber",
    "SamplePrinter": "subscriber",
    "SampleQueue": "subscriber",
    "receive_loop": "subscriber",
    "subscribe": "subscriber",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)
