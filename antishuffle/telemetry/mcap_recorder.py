"""Recording telemetry as MCAP: one channel per key, JSON messages, JSON Schemas from the
telemetry schema (``schema.json_schema``), for Foxglove, PlotJuggler and the ``mcap`` tools.

Each sample becomes one message on the channel of its key (topic = the key expression),
``log_time`` = when it was received (ns since the epoch), ``publish_time`` the same, and
``sequence`` = the sample's ``seq``.  A key the schema does not know gets a channel without
a schema; a payload that did not decode is counted in ``skipped`` and not written (the file
holds JSON only).  Chunks are small (64 KiB, ~1.5 s of the three 50 Hz streams), so a killed
recorder loses at most that; a normal end, SIGINT/SIGTERM or an exception writes the summary
and index (``close``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

from antishuffle import __version__
from antishuffle.telemetry.schema import json_schema, stream_for_key
from antishuffle.telemetry.subscriber import ReceivedSample

CHUNK_BYTES = 64 * 1024


class McapRecorder:
    """Writes each sample to an MCAP file; closes once, on every exit path."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.count = 0
        self.skipped = 0
        self._file: IO[bytes] | None = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"antishuffle {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def _channel(self, key: str) -> int:
        channel = self._channels.get(key)
        if channel is None:
            stream = stream_for_key(key)
            schema_id = 0
            if stream is not None:
                schema_id = self._schemas.get(stream.name, 0)
                if not schema_id:
                    schema_id = self._writer.register_schema(
                        name=stream.name, encoding="jsonschema",
                        data=json.dumps(json_schema(stream), separators=(",", ":")).encode())
                    self._schemas[stream.name] = schema_id
            channel = self._writer.register_channel(topic=key, message_encoding="json", schema_id=schema_id)
            self._channels[key] = channel
        return channel

    def write(self, sample: ReceivedSample) -> None:
        if self._file is None:
            raise ValueError(f"recorder {self.path} is closed")
        if sample.error is not None:
            self.skipped += 1
            return
        stamp_ns = int(sample.received_unix_s * 1e9)
        seq = sample.data.get("seq") if isinstance(sample.data, dict) else None
        self._writer.add_message(channel_id=self._channel(sample.key), log_time=stamp_ns, publish_time=stamp_ns,
                                 sequence=seq if isinstance(seq, int) and 0 <= seq < 2**32 else 0,
                                 data=json.dumps(sample.data, separators=(",", ":")).encode())
        self.count += 1

    __call__ = write

    @property
    def closed(self) -> bool:
        return self._file is None

    def close(self) -> None:
        """Write the summary and index, close the file; safe to call twice."""
        f, self._file = self._file, None
        if f is not None:
            try:
                self._writer.finish()
            finally:
                f.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


__all__ = ["CHUNK_BYTES", "McapRecorder"]
