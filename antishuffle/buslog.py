"""Writing bus logs: python-can's writer for the file's extension, and MF4 with the bus
contract attached.

An MF4 log (ASAM MDF 4, written by python-can's ``MF4Writer`` through ``asammdf``) holds the
raw frames as the ASAM bus-logging channels ``CAN_DataFrame``; ``log_writer`` embeds the DBC
(``antishuffle.dbc``) as the attachment those channels reference, so the file carries what
decodes it: asammdf's ``extract_bus_logging`` with ``mf4_dbc`` gives the physical signals.
"""

from __future__ import annotations

import importlib.util
from datetime import datetime
from pathlib import Path

import can

from antishuffle import deferred_mf4
from antishuffle.bus.dbc import find_dbc_path


class MissingExtraError(RuntimeError):
    """An optional package is missing; the message names the install command."""


def log_suffix(path: Path) -> str:
    """The format's extension of ``path``, lower case: ``.log`` for ``x.log.gz``."""
    suffixes = [s.lower() for s in path.suffixes]
    return suffixes[-2] if len(suffixes) >= 2 and suffixes[-1] == ".gz" else path.suffix.lower()


def need_asammdf(path: Path) -> None:
    if log_suffix(Path(path)) != ".mf4":
        return
    deferred_mf4.load()   # a service defers asammdf until an MF4 is asked for
    if importlib.util.find_spec("asammdf") is None:
        raise MissingExtraError(f"{path}: MF4 needs asammdf: pip install 'antishuffle[mf4]'")


def _to_the_ms(t_s: float) -> float:
    """A start time as ASC and BLF keep it: cut to the millisecond (python-can's BLF writer's own rule)."""
    return int(t_s * 1000) / 1000


class _ASCWriterFrom(can.ASCWriter):
    """python-can's ASC writer with its trigger block begun at ``start_s`` instead of at the
    first frame's time.  python-can writes a frame stamped before the first one as its raw
    epoch (an ASC time is an offset >= 0 from the block's date), and dates the block to the
    millisecond while counting offsets from the exact first stamp; from ``start_s`` cut to
    the millisecond, date + offset is every frame's time to the microsecond."""

    def __init__(self, file, start_s: float, **kwargs) -> None:
        super().__init__(file, **kwargs)
        self._start_s = _to_the_ms(start_s)

    def log_event(self, message: str, timestamp: float | None = None) -> None:
        if not self.header_written:
            # python-can's first log_event, at start_s instead of this event's time
            self.started = self.last_timestamp = self._start_s
            begun = self._format_header_datetime(datetime.fromtimestamp(self._start_s))
            self.file.write(f"Begin Triggerblock {begun}\n")
            self.header_written = True
            super().log_event("Start of measurement")
        super().log_event(message, timestamp)


def log_writer(path: Path, dbc_path: Path | None = None, *, start_s: float | None = None) -> can.Listener:
    """The writer for ``path`` (format by extension); an ``.mf4`` gets ``dbc_path`` (default:
    the project's DBC) embedded, referenced by its CAN channels (python-can's MF4Writer does
    that given the database).  ``start_s``, the earliest stamp of the frames to come, starts
    an ASC or BLF there: python-can starts them at the first frame, and a frame stamped
    before it is written wrong (ASC: its raw epoch) or moved to the start (BLF).  Call
    ``stop()`` to finish it."""
    path = Path(path)
    need_asammdf(path)
    suffix = path.suffix.lower()
    if suffix == ".mf4":
        return can.Logger(str(path), database=str(Path(dbc_path) if dbc_path else find_dbc_path()))
    if suffix == ".asc" and start_s is not None:
        return _ASCWriterFrom(str(path), start_s)
    writer = can.Logger(str(path))
    if suffix == ".blf" and start_s is not None:
        writer.start_timestamp = _to_the_ms(start_s)     # python-can sets it at the first frame otherwise
    return writer


def mf4_dbc(path: Path) -> tuple[str, bytes] | None:
    """(file name, bytes) of the DBC attached to the MF4 file ``path``, or None."""
    deferred_mf4.load()
    # asammdf is the optional mf4 extra (and slow to import): loaded only to read an MF4
    from asammdf import MDF

    with MDF(str(path)) as mdf:
        for index, attachment in enumerate(mdf.attachments):
            if str(attachment.file_name).lower().endswith(".dbc"):
                data, name, _ = mdf.extract_attachment(index)
                return Path(str(name)).name, bytes(data)
    return None


__all__ = ["MissingExtraError", "log_suffix", "log_writer", "mf4_dbc", "need_asammdf"]
