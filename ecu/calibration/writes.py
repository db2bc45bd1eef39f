"""A calibration write as it arrives (key, payload bytes, attachment bytes) to its decision.

``decide`` is what every write over the network goes through before ``CalibrationExchange.submit``
(the decision point XCP uses as well): it never raises, whatever the bytes.  The answer is
``staged`` (the result follows once the 50 Hz task has applied it), ``unchanged`` or
``rejected`` with the reason.  Free of Zenoh, so that property tests feed it directly.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass
from typing import Any

from ecu.calibration.checks import CalibrationError
from ecu.calibration.exchange import CalibrationExchange, Request

MAX_PAYLOAD_BYTES = 64 * 1024   # a full 3x3 matrix is ~100 bytes; a whole batch a few kB
MAX_LABEL = 200                 # request_id and source, as stored in results and the change log
BATCH = "batch"                 # the key of a write of several parameters at once

STAGED, UNCHANGED, REJECTED = "staged", "unchanged", "rejected"


@dataclass(frozen=True, slots=True)
class Decision:
    status: str                  # STAGED, UNCHANGED or REJECTED
    request_id: str
    source: str
    writer: str
    reason: str | None = None    # why REJECTED
    request: Request | None = None


def strict_json(data: bytes) -> Any:
    """JSON as the standard defines it: no NaN, Infinity (Python's json accepts them)."""
    def no_constant(name: str) -> Any:
        raise ValueError(f"{name} is not a JSON number")

    return json.loads(data.decode("utf-8"), parse_constant=no_constant)


def parse_attachment(attachment: bytes | None) -> tuple[str, str]:
    """(request_id, source) of a write's attachment ``{"request_id": ..., "source": ...}``; a
    fresh id and "unknown" for what is missing or malformed (the write is still decided)."""
    request_id, source = uuid.uuid4().hex, "unknown"
    if attachment and len(attachment) <= MAX_PAYLOAD_BYTES:
        try:
            meta = strict_json(attachment)
        except (ValueError, UnicodeDecodeError, RecursionError):
            return request_id, source
        if isinstance(meta, dict):
            request_id = str(meta.get("request_id") or request_id)[:MAX_LABEL]
            source = str(meta.get("source") or source)[:MAX_LABEL]
    return request_id, source


def parse_write(key: str, payload: bytes) -> dict[str, Any]:
    """The changes a write asks for: ``{key: value}``, or a batch's ``changes``; raises
    ``CalibrationError`` for what is not one."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise CalibrationError(key, f"the payload has {len(payload)} bytes, more than {MAX_PAYLOAD_BYTES}")
    try:
        value = strict_json(payload)
    except RecursionError:
        raise CalibrationError(key, "the payload is nested too deeply to be a parameter value") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise CalibrationError(key, f"the payload is not JSON: {str(exc)[:120]}") from None
    if key != BATCH:
        return {key: value}
    if not isinstance(value, dict) or not isinstance(value.get("changes"), dict) or set(value) != {"changes"}:
        raise CalibrationError(BATCH, 'expected {"changes": {"<key>": value, ...}}')
    return value["changes"]


def decide(exchange: CalibrationExchange, key: str, payload: bytes, attachment: bytes | None = None, *,
           writer: str = "") -> Decision:
    """Decide one write of ``payload`` to parameter ``key`` (relative to the params prefix, or
    ``batch``) by ``writer`` (the identity the transport authenticated).  Never raises."""
    request_id, source = parse_attachment(attachment)
    try:
        request = exchange.submit(parse_write(key, payload), source=source, request_id=request_id, writer=writer)
    except CalibrationError as exc:
        return Decision(REJECTED, request_id, source, writer, reason=str(exc))
    except Exception as exc:  # noqa: BLE001 - submit turns its own into CalibrationError; this is the net
        return Decision(REJECTED, request_id, source, writer,
                        reason=f"the write could not be handled ({type(exc).__name__}: {str(exc)[:120]})")
    return Decision(STAGED if request.changes else UNCHANGED, request_id, source, writer, request=request)


__all__ = ["BATCH", "Decision", "MAX_PAYLOAD_BYTES", "REJECTED", "STAGED", "UNCHANGED", "decide", "parse_attachment",
           "parse_write", "strict_json"]
