"""Frames from a log file of any format python-can reads, or from a live bus.

``load_log(path)`` reads every frame of a file into a ``FrameLog``: the frames in file
order, with numpy arrays of their timestamps and ids for the analysis. The reader is
chosen by the file's extension (python-can's readers: ``.blf .asc .log .trc .csv .db``,
``.mf4`` when ``asammdf`` is installed, any of them ``.gz``-compressed).

Damage is not silent. ``LogReadError`` is raised for: a reader that fails part-way (reading
stops there), a line a reader skipped with a warning, an incomplete last line (a text log
cut off), an ASC trigger block without its ``End TriggerBlock``, a BLF shorter than its
header says or whose header was never written (the writer was not stopped), an MF4 whose
blocks link past its end or whose CAN channels' attachment (the DBC) is lost: its frames
are all read, but the file no longer decodes itself. asammdf's own output on such a file
(tracebacks on stdout, log lines, a failing ``__del__``) is kept off the screen. Its message
names the file and the position (line for text formats, byte offset of the BLF object for
binary ones) and how many frames were read before; ``error.partial`` is the ``FrameLog``
of the frames read, for a report of what is still there. Not detectable here: python-can's
ASC and TRC readers pass over lines they do not recognize without a word (an ASC file
holds many kinds of events), and a text log cut exactly at a line end looks complete.

Timestamps are python-can's: seconds, float, since the epoch.  An ASC file's times are
offsets from its ``date`` header (the trigger block's date, where it has one): they are
read as that date plus the offset (the date in local time, as python-can writes and reads
it), so a dated ASC converts to a candump log or BLF with its true times; an ASC without a
date, or with one python-can cannot parse, gives the offsets alone (from 0 s).  An ASC
written with ``timestamps relative``, each time since the previous event, is summed up
here.  A candump line with a classic frame's raw DLC (``123#<8 bytes>_C``, ``candump -8``),
which python-can's reader fails on, reads as 8 bytes with DLC 8, as can-utils' own
``log2asc`` and a SocketCAN receiver without the raw-DLC option see it.

``capture(bus, duration_s=..., count=...)`` collects frames from an open bus, for a test
that checks a live bus with the same helpers.

``decoded_frames(log, message)`` is the one decoder of a log's signals: through the DBC's
codec, so a frame that fails its length, E2E CRC or range check is left out.
"""

from __future__ import annotations

import contextlib
import gc
import io
import logging
import os
import re
import struct
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import can
import numpy as np
from can.io.generic import BinaryIOMessageReader, TextIOMessageReader
from can.io.player import MESSAGE_READERS

from antishuffle.bus import MessageCodec, load_database
from antishuffle.bus.node import recv_frame
from antishuffle.buslog import log_suffix
from antishuffle.errors import UnusableFileError
from antishuffle.timing.formats import binary_data, wrong_format

_BLF_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
"""The first fields of a BLF file header (python-can's ``FILE_HEADER_STRUCT``):
signature, header size, application id/version (4 bytes), API version (4 bytes),
file size, uncompressed size, object count, objects read, start time, stop time."""
_BLF_FILE_HEADER_SIZE = 144
_BLF_OBJECT_HEADER_SIZE = 16  # "LOBJ", header size, header version, object size, type


class LogReadError(Exception):
    """A log file could not be read to its end.

    Attributes:
        path: the file.
        position: where reading stopped, e.g. ``"line 1234"`` or ``"byte 8192"``.
        frames_read: how many frames were read before the damage.
        partial: the ``FrameLog`` of those frames.
        reason: what went wrong.
    """

    def __init__(self, path: Path, position: str, reason: str, partial: FrameLog) -> None:
        self.path = path
        self.position = position
        self.reason = reason
        self.partial = partial
        self.frames_read = len(partial)
        last = (f", last good frame at t = {partial.timestamps[-1]:.6f} s"
                if len(partial) else "")
        super().__init__(f"{path}: damaged at {position}: {reason} "
                         f"({self.frames_read} frames read before{last})")


@dataclass
class FrameLog:
    """Frames in file (or capture) order, plus arrays of their timestamps and ids.

    ``messages`` are the python-can messages as read; ``timestamps`` (s), ``ids`` and
    ``extended`` are numpy arrays of the same length, built once.
    """

    messages: list[can.Message]
    source: str = "<frames>"
    timestamps: np.ndarray = field(init=False, repr=False)
    ids: np.ndarray = field(init=False, repr=False)
    extended: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.timestamps = np.fromiter((m.timestamp for m in self.messages), dtype=float,
                                      count=len(self.messages))
        self.ids = np.fromiter((m.arbitration_id for m in self.messages), dtype=np.int64,
                               count=len(self.messages))
        self.extended = np.fromiter((bool(m.is_extended_id) for m in self.messages), dtype=bool,
                                    count=len(self.messages))

    def __len__(self) -> int:
        return len(self.messages)

    def __repr__(self) -> str:
        return f"FrameLog({self.source!r}, {len(self.messages)} frames)"

    def __iter__(self) -> Iterator[can.Message]:
        return iter(self.messages)

    def data_frame_mask(self) -> np.ndarray:
        """True for data frames: not error frames, not remote frames."""
        return np.fromiter((not (m.is_error_frame or m.is_remote_frame) for m in self.messages),
                           dtype=bool, count=len(self.messages))


class _CountingLines:
    """A text file that counts the lines handed out, so that a reader's failure has a line
    number. python-can's text readers only iterate over their file."""

    def __init__(self, file) -> None:
        self._file = file
        self.line = 0
        self.name = getattr(file, "name", None)

    def __iter__(self) -> _CountingLines:
        return self

    def __next__(self) -> str:
        line = next(self._file)
        self.line += 1
        return line

    def readline(self, *args) -> str:
        line = self._file.readline(*args)
        if line:
            self.line += 1
        return line

    @property
    def closed(self) -> bool:
        return self._file.closed

    def close(self) -> None:
        self._file.close()


class _CandumpLines(_CountingLines):
    """The lines of a candump log, a classic frame's raw DLC suffix taken off: ``candump
    -L -8`` writes a DLC of 9..15 (8 data bytes) as ``123#1122334455667788_C``, which
    python-can's reader fails on.  Read as SocketCAN delivers it without the raw-DLC
    option: 8 bytes, DLC 8."""

    _RAW_DLC = re.compile(r"^(\(\S+\)\s+\S+\s+[0-9A-Fa-f]+#(?:R[0-9]?|[0-9A-Fa-f]*))_[0-9A-Fa-f](?=\s|$)")

    def __next__(self) -> str:
        return self._RAW_DLC.sub(r"\1", super().__next__().lstrip(), count=1)


class _ObjectTracking:
    """A binary file that remembers where the last BLF object header was read: the position
    of damage inside a container is the container's."""

    def __init__(self, file, header_size: int) -> None:
        self._file = file
        self._header_size = header_size
        self.object_start = 0

    def read(self, size: int = -1) -> bytes:
        if size == self._header_size:
            self.object_start = self._file.tell()
        return self._file.read(size)

    def __getattr__(self, name: str):
        return getattr(self._file, name)


class _Problems(logging.Handler):
    """Collects what python-can logs at WARNING: a reader skipping a line it cannot parse,
    a writer dropping a frame its format cannot hold."""

    def __init__(self, where) -> None:
        super().__init__(logging.WARNING)
        self._where = where
        self.found: list[tuple[str, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.found.append((self._where(), record.getMessage()))


@contextmanager
def python_can_warnings(where: Callable[[], str]) -> Iterator[_Problems]:
    """While inside, what python-can logs at WARNING is collected as (``where()``, message)
    in the yielded ``.found``, instead of printed one line each."""
    problems = _Problems(where)
    can_logger = logging.getLogger("can")
    can_logger.addHandler(problems)
    try:
        yield problems
    finally:
        can_logger.removeHandler(problems)


@contextmanager
def _asammdf_quiet(path: Path) -> Iterator[list[str]]:
    """While inside, asammdf reading the MF4 ``path`` prints nothing: on a damaged file it
    prints the traceback of what it skips (a lost attachment) to stdout, logs others, and a
    half-opened file's ``__del__`` fails.  What it logs at WARNING is in the yielded list,
    for the damage report; a failure's half-opened file is dropped inside, so that its
    ``__del__`` fails here and not at the program's exit."""
    said: list[str] = []
    if log_suffix(path) != ".mf4":
        yield said
        return
    logger = logging.getLogger("asammdf")
    collector = _Problems(lambda: "")
    previous_hook, propagate = sys.unraisablehook, logger.propagate
    logger.addHandler(collector)
    logger.propagate = False
    sys.unraisablehook = lambda unraisable: _unless_asammdf(unraisable, previous_hook)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield said
            said += [text for _, text in collector.found]
    except BaseException as exc:
        _drop_frames(exc)
        raise
    finally:
        gc.collect()                 # a half-opened MDF in a reference cycle dies here too
        sys.unraisablehook, logger.propagate = previous_hook, propagate
        logger.removeHandler(collector)


def _unless_asammdf(unraisable, hook) -> None:
    """``hook(unraisable)`` unless asammdf raised it (the ``__del__`` of a file it could not open)."""
    if not getattr(unraisable.object, "__module__", "").startswith("asammdf"):
        hook(unraisable)


def _drop_frames(exc: BaseException | None) -> None:
    """Free the locals of the finished frames of ``exc`` and of its causes (a half-opened
    MDF among them)."""
    while exc is not None:
        traceback.clear_frames(exc.__traceback__)
        exc = exc.__cause__ or exc.__context__


# asammdf's words for a block or link past the end of the file
_PAST_THE_END = ("seek out of range", "unpack requires a buffer", "exceeds the file size")


def _open_failure(path: Path, where: str, reason: str) -> tuple[str, str]:
    """(position, reason) of a reader that could not open ``path``: an MF4 whose blocks
    link past its end is cut short (asammdf says only where it failed to seek)."""
    if log_suffix(path) == ".mf4" and any(words in reason for words in _PAST_THE_END):
        return f"byte {path.stat().st_size}", f"truncated: its blocks link past its end ({reason})"
    return where, reason


def _mf4_attachment_problems(path: Path) -> list[tuple[str, str]]:
    """An MF4 whose CAN channels reference an attachment (the DBC ``convert`` and ``record``
    attach) that is not there: asammdf drops an attachment it cannot read, and the frames
    read as if nothing were missing."""
    # asammdf only here, where an MF4 is read: the MF4 reader has imported it already
    from asammdf import MDF

    with MDF(str(path)) as mdf:
        referenced = {ch.attachment for group in mdf.groups for ch in group.channels
                      if ch.name.startswith("CAN_") and ch.attachment is not None}
        missing = sorted(i for i in referenced if i >= len(mdf.attachments))
        first_block_byte = mdf.header.first_attachment_addr
    if not missing:
        return []
    size = path.stat().st_size
    if first_block_byte > 0:             # the header links it: it was written, and is cut off
        return [(f"byte {min(first_block_byte, size)}", f"truncated: the attachment its CAN channels "
                 f"reference (the DBC) is cut off at byte {size}; the frames are intact")]
    return [(f"byte {size}", "the attachment its CAN channels reference (the DBC) is missing; the frames "
                             "are intact")]


def _reader_class(path: Path) -> type | None:
    return MESSAGE_READERS.get(path.suffix.lower())


def load_log(path: str | os.PathLike[str]) -> FrameLog:
    """Every frame of the log file ``path``, in file order.

    Raises ``FileNotFoundError``, ``ValueError`` for an extension python-can cannot read
    here, and ``LogReadError`` (with ``.partial``) for a damaged file: a reader failure
    (reading stops there), a line a reader skipped as unparsable, an incomplete last line,
    an ASC trigger block without its end, a BLF shorter than its header says or whose
    header was never written.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such log file")
    _refuse(path, wrong_format)          # a file of another format fails its reader in its words
    reader_class = _reader_class(path)
    messages: list[can.Message] = []
    lines: list[int] = []                # text formats: the line each frame came from
    counter: _CountingLines | None = None
    binary: _ObjectTracking | None = None

    def position() -> str:
        if counter is not None:
            return f"line {max(counter.line, 1)}"
        if binary is not None and not binary.closed:
            return f"byte {binary.object_start}"
        return f"frame {len(messages) + 1}"

    def damaged(where: str, reason: str) -> LogReadError:
        return LogReadError(path, where, reason, FrameLog(messages, str(path)))

    # asammdf's own output on a damaged MF4 is kept off the screen: what it logged is a problem
    with _asammdf_quiet(path) as asammdf_said:
        try:
            if reader_class is not None and issubclass(reader_class, TextIOMessageReader):
                # undecodable bytes reach the parser (and fail on their line) instead of
                # failing the decoder a whole buffer ahead of it
                lines_of = _CandumpLines if reader_class is can.CanutilsLogReader else _CountingLines
                counter = lines_of(path.open("r", encoding="utf-8", errors="surrogateescape"))
                # python-can reads ASC times from 0 s by default, dropping the file's date
                dated = {"relative_timestamp": not _asc_dated(path)} if reader_class is can.ASCReader else {}
                reader = reader_class(counter, **dated)
            elif reader_class is not None and issubclass(reader_class, BinaryIOMessageReader) and path.suffix.lower() == ".blf":
                # BLF only: its object headers locate damage (asammdf reads MF4 from a path)
                binary = _ObjectTracking(path.open("rb"), _BLF_OBJECT_HEADER_SIZE)
                reader = reader_class(binary)
            else:  # sqlite, mf4, .gz, plug-ins: python-can opens the file itself
                reader = can.LogReader(str(path))
        except (ImportError, NotImplementedError) as exc:
            raise ValueError(f"{path}: cannot read this format here: {exc}") from exc
        except ValueError as exc:
            if "No read support" in str(exc):
                raise ValueError(f"{path}: {exc}") from None
            raise damaged(*_open_failure(path, position(), f"bad header: {exc}")) from exc
        except Exception as exc:  # noqa: BLE001 - an unreadable header is damage at the start
            raise damaged(*_open_failure(path, "byte 0" if binary is not None else position(),
                                         f"bad header: {type(exc).__name__}: {exc}")) from exc

        failure: tuple[str, str] | None = None
        with python_can_warnings(position) as problems:
            try:
                for msg in reader:
                    messages.append(msg)
                    if counter is not None:
                        lines.append(counter.line)
            except Exception as exc:  # noqa: BLE001 - any reader failure is damage at this position
                failure = (position(), f"{type(exc).__name__}: {exc}")
            finally:
                reader.stop()
        if log_suffix(path) == ".mf4" and failure is None:
            problems.found += _mf4_attachment_problems(path)
        problems.found += [(position(), said) for said in asammdf_said]

    found = list(problems.found)
    if failure is None and counter is not None:
        text_problems = _text_file_problems(path, reader_class, messages, lines)
        cut = {where for where, reason in text_problems if reason.startswith("truncated")}
        found = [p for p in found if p[0] not in cut] + text_problems  # the cut line once
    if failure is not None:
        found.append(failure)
    if not found and reader_class is can.BLFReader:
        found += _blf_header_problems(path)
    if reader_class is can.ASCReader and getattr(reader, "timestamps_format", None) == "relative":
        _accumulate_relative_times(messages, reader.start_time)
    if found and not messages:
        _refuse(path, binary_data)
    if found:
        where, reason = found[0]
        more = f" (and {len(found) - 1} more problems)" if len(found) > 1 else ""
        raise damaged(where, reason + more)
    return FrameLog(messages, str(path))


def _refuse(path: Path, check: Callable[[Path, str], str | None]) -> None:
    """``UnusableFileError`` if ``check`` (of antishuffle.timing.formats) says the log
    ``path`` is not of its extension's format."""
    problem = check(path, log_suffix(path))
    if problem is not None:
        raise UnusableFileError(f"no CAN frames in {path}: {problem}")


def require_frames(log: FrameLog, path: Path, damage: LogReadError | None = None) -> FrameLog:
    """``log`` (read from ``path``; ``damage`` if reading stopped early), if it holds a frame.

    A reader finds no frame in an empty file, a file of another format under this extension,
    or an MF4 of signals without a bus-logging group, and says nothing: a command would
    report "0 frames" as a success.  ``UnusableFileError`` says what the file is instead."""
    if len(log):
        return log
    suffix = Path(path).suffix.lower()
    if Path(path).stat().st_size == 0:   # before the damage: a binary reader fails on 0 bytes
        why = "the file is empty"
    elif damage is not None:
        why = f"damaged at {damage.position}, before the first frame: {damage.reason}"
    elif suffix == ".mf4":
        why = ("it has no CAN bus-logging group (CAN_DataFrame channels): an MF4 of signals is not a "
               "bus log; convert a bus log to .mf4 instead")
    else:
        why = f"it is not a {suffix or 'known'} bus log, or one without frames; check the file and its extension"
    raise UnusableFileError(f"no CAN frames in {path}: {why}")


def _text_file_problems(path: Path, reader_class: type, messages: list[can.Message],
                        lines: list[int]) -> list[tuple[str, str]]:
    """An incomplete last line (the frame read from it is dropped: it may be cut short),
    and an ASC trigger block that was begun but never ended (python-can's writer ends it
    in ``stop()``)."""
    found = []
    with path.open("rb") as fh:
        size = fh.seek(0, os.SEEK_END)
        fh.seek(max(0, size - 4096))
        tail = fh.read()
    if size and not tail.endswith(b"\n"):
        with path.open("rb") as fh:
            last_line = sum(chunk.count(b"\n") for chunk in iter(lambda: fh.read(1 << 20), b"")) + 1
        while lines and lines[-1] == last_line:
            lines.pop()
            messages.pop()
        found.append((f"line {last_line}", "truncated: the last line is incomplete (no line end)"))
    if reader_class is can.ASCReader:
        with path.open("rb") as fh:           # the writer begins the block with its first
            head = fh.read(1 << 16).lower()   # frame and ends it in stop()
            fh.seek(max(0, size - (1 << 16)))
            end = fh.read().lower()
        if b"begin triggerblock" in head and b"end triggerblock" not in end:
            found.append((f"byte {size}", "the ASC trigger block has no 'End TriggerBlock': "
                                          "the writer was not stopped, or the file is truncated"))
    return found


def _asc_dated(path: Path) -> bool:
    """Whether the header of the ASC file ``path`` (and the trigger blocks in its first
    64 KiB) carry dates python-can can parse: then its times are read from them."""
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        head = fh.read(1 << 16)
    dates = re.findall(r"^\s*(?:date|begin\s+triggerblock)\s+\w+\s+(.+?)\s*$", head,
                       re.IGNORECASE | re.MULTILINE)
    try:
        for date in dates:
            can.ASCReader._datetime_to_timestamp(date)
    except ValueError:
        return False
    return bool(dates)


def _accumulate_relative_times(messages: list[can.Message], start_s: float) -> None:
    """ASC ``timestamps relative``: each time is the delta to the previous event (read as
    ``start_s``, the file's date, plus the delta)."""
    total = start_s
    for msg in messages:
        total += msg.timestamp - start_s
        msg.timestamp = total


def _blf_header_problems(path: Path) -> list[tuple[str, str]]:
    """python-can's BLF reader stops silently at a truncated container; the header says
    how long the file should be (written by the writer's ``stop()``)."""
    actual = path.stat().st_size
    with path.open("rb") as fh:
        header = _BLF_HEADER.unpack(fh.read(_BLF_HEADER.size))
    declared_size, object_count = header[10], header[12]
    if declared_size == _BLF_FILE_HEADER_SIZE and object_count == 0 and actual > declared_size:
        return [(f"byte {_BLF_FILE_HEADER_SIZE}",
                 "the BLF header was never finalized: the writer was not stopped "
                 f"(header says {declared_size} bytes, the file has {actual})")]
    if actual < declared_size:
        return [(f"byte {actual}", f"truncated: the BLF header says {declared_size} bytes "
                                   f"({object_count} objects), the file ends at byte {actual}")]
    return []


LogLike = Union[str, "os.PathLike[str]", FrameLog, Iterable[can.Message]]
"""What the analysis and assertion functions take as a log (see ``as_frame_log``)."""


def as_frame_log(log: LogLike) -> FrameLog:
    """A ``FrameLog`` from a path, a ``FrameLog``, or any iterable of ``can.Message``
    (e.g. frames captured from a live bus)."""
    if isinstance(log, FrameLog):
        return log
    if isinstance(log, (str, os.PathLike)):
        return load_log(log)
    return FrameLog(list(log), "<captured frames>")


def capture(bus: can.BusABC, *, duration_s: float | None = None, count: int | None = None,
            stop: threading.Event | None = None, clock=time.monotonic) -> FrameLog:
    """Frames received on ``bus`` for ``duration_s`` seconds or until ``count`` frames or
    until ``stop`` is set, whichever comes first (give at least one of the three)."""
    if duration_s is None and count is None and stop is None:
        raise ValueError("give duration_s, count or stop")
    deadline = None if duration_s is None else clock() + duration_s
    messages: list[can.Message] = []
    while (count is None or len(messages) < count) and not (stop is not None and stop.is_set()):
        timeout = 0.1 if deadline is None else deadline - clock()
        if timeout <= 0.0:
            break
        msg = recv_frame(bus, timeout=min(timeout, 0.1))
        if msg is not None:
            messages.append(msg)
    return FrameLog(messages, f"<bus {getattr(bus, 'channel_info', 'capture')}>")


def decoded_frames(log: LogLike, message: str, *, codec: MessageCodec | None = None,
                   relative: bool = False) -> list[tuple[float, dict[str, float]]]:
    """(timestamp, signals) of every frame of ``message`` in ``log`` that passes the
    receive checks of the DBC codec (length, E2E CRC, signal ranges), in log order.
    ``relative``: the time since the log's first frame instead, to the microsecond (the
    simulated time of a lockstep log, whose first frame is at its start epoch; a date as a
    float64 resolves about 0.24 us).

    The alive-counter sequence is not checked (a log may hold several runs or senders);
    the signals are physical values without CRC and counter.  A frame that fails is left
    out -- a corrupted frame, or a forged one made without the data id -- so a test that
    needs every frame should count them."""
    codec = codec if codec is not None else MessageCodec(load_database())
    frame_id = codec.frame_id(message)
    frames = as_frame_log(log)
    start = float(frames.timestamps[0]) if relative and len(frames) else None
    out = []
    for msg in frames:
        if msg.arbitration_id != frame_id or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            continue
        result = codec.decode(frame_id, bytes(msg.data), dlc=msg.dlc)
        if result.ok:
            t = msg.timestamp if start is None else round(msg.timestamp - start, 6)
            out.append((t, dict(result.signals)))
    return out
