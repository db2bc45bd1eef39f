"""What the ECU and the plant publish to: the ``TelemetrySink`` protocol and the sinks that
need no Zenoh.

    TelemetrySink    the protocol: ``publish(stream, t_s, fields)``, one method per stream
                     (``publish_telemetry``, ``publish_status``, ``publish_truth``), ``close``
    SinkBase         the per-stream methods written once, on top of ``publish``: every sink
                     derives from it (``TelemetryPublisher`` of publisher.py too)
    NullPublisher    telemetry off: every call does nothing (the publisher's interface)
    RecordingSink    keeps every sample's fields per stream (the replay, tests), and may pass
                     each one on to another sink

No Zenoh import here: a service with telemetry off never loads Zenoh.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from antishuffle.telemetry.schema import DEFAULT_KEY_PREFIX, ECU_STATUS, ECU_TELEMETRY, PLANT_TRUTH, STREAMS


class TelemetrySink(Protocol):
    """What the ECU and the plant publish to."""

    def publish(self, stream: str, t_s: float, fields: Mapping[str, Any]) -> bool: ...
    def publish_telemetry(self, t_s: float, fields: Mapping[str, Any]) -> bool: ...
    def publish_status(self, t_s: float, fields: Mapping[str, Any]) -> bool: ...
    def publish_truth(self, t_s: float, fields: Mapping[str, Any]) -> bool: ...
    def close(self) -> None: ...


class SinkBase:
    """A sink is its ``publish``; the per-stream methods are the same for all of them."""

    def publish(self, stream: str, t_s: float, fields: Mapping[str, Any]) -> bool:
        raise NotImplementedError

    def publish_telemetry(self, t_s: float, fields: Mapping[str, Any]) -> bool:
        """``publish("ecu/telemetry", ...)``: the ECU's per-step sample."""
        return self.publish(ECU_TELEMETRY.name, t_s, fields)

    def publish_status(self, t_s: float, fields: Mapping[str, Any]) -> bool:
        """``publish("ecu/status", ...)``: the ECU's slow summary."""
        return self.publish(ECU_STATUS.name, t_s, fields)

    def publish_truth(self, t_s: float, fields: Mapping[str, Any]) -> bool:
        """``publish("plant/truth", ...)``: the plant's true state."""
        return self.publish(PLANT_TRUTH.name, t_s, fields)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class NullPublisher(SinkBase):
    """The ``TelemetryPublisher`` interface with telemetry switched off: every call does nothing."""

    key_prefix = DEFAULT_KEY_PREFIX
    strict = False
    closed = False
    error_count = 0

    def publish(self, stream: str, t_s: float, fields: Mapping[str, Any]) -> bool:
        return False

    @property
    def keys(self) -> dict[str, str]:
        return {}

    @property
    def stats(self) -> dict:
        return {}

    def has_subscribers(self, stream: str) -> bool:
        return False


class RecordingSink(SinkBase):
    """Keeps every sample as ``{"t_s": ..., **fields}`` in ``samples[stream]`` and, with
    ``then``, passes it on (its result is then ``then``'s)."""

    def __init__(self, then: TelemetrySink | None = None) -> None:
        self.samples: dict[str, list[dict[str, Any]]] = {name: [] for name in STREAMS}
        self._then = then

    def publish(self, stream: str, t_s: float, fields: Mapping[str, Any]) -> bool:
        self.samples[stream].append({"t_s": t_s, **fields})
        return self._then.publish(stream, t_s, fields) if self._then is not None else True

    @property
    def telemetry(self) -> list[dict[str, Any]]:
        """The ``ecu/telemetry`` samples."""
        return self.samples[ECU_TELEMETRY.name]

    @property
    def status(self) -> list[dict[str, Any]]:
        """The ``ecu/status`` samples."""
        return self.samples[ECU_STATUS.name]

    @property
    def truth(self) -> list[dict[str, Any]]:
        """The ``plant/truth`` samples."""
        return self.samples[PLANT_TRUTH.name]
