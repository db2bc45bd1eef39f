"""What a log file's content says its format is, where its extension says another.

python-can picks a reader by the extension; given a file of another format it fails on its
first line with words of its own ("too many values to unpack", "the last line is
incomplete") or reads nothing.  ``wrong_format`` tells it from the file's first bytes,
before it is read: the magic of a binary format (BLF ``LOGG``, MF4 ``MDF``, SQLite, gzip),
the first line of a text one (ASC ``date``/``base``, TRC ``;$FILEVERSION``, a candump
frame, python-can's CSV header), a binary format's missing magic, and a CSV header other
than python-can's (the one layout its CSV reader takes: columns by position).
``binary_data`` tells a text format's file that holds binary data, once nothing could be
read from it (a text log with a damaged start still reads with its damage reported).
"""

from __future__ import annotations

import re
from pathlib import Path

_HEAD_BYTES = 4096

CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"
"""python-can's CSV header: its reader skips the first line and takes the columns by position."""

# what each format is called in a message, by extension
NAMES = {".blf": "a BLF file", ".mf4": "an MF4 file", ".db": "an SQLite database", ".asc": "ASC text",
         ".log": "a candump log", ".trc": "a PEAK TRC file", ".csv": "python-can CSV"}

# the first bytes of the binary formats (an MF4 still being written begins "UnFinMF ")
_MAGIC = {".blf": (b"LOGG",), ".mf4": (b"MDF     ", b"UnFinMF "), ".db": (b"SQLite format 3\x00",)}
_GZIP = b"\x1f\x8b"

# the first line that is not blank, of the text formats
_FIRST_LINES = (
    (re.compile(r"(date|base)\s", re.IGNORECASE), ".asc"),
    (re.compile(r";(\$FILEVERSION|#{5,})"), ".trc"),
    (re.compile(r"\(\d+(\.\d+)?\)\s+\S+\s+[0-9A-Fa-f]{1,8}#"), ".log"),
    (re.compile(re.escape(CSV_HEADER) + r"\s*$"), ".csv"),
)


def _head(path: Path) -> bytes:
    with path.open("rb") as fh:
        return fh.read(_HEAD_BYTES)


def _first_line(head: bytes) -> str:
    text = head.decode("utf-8", errors="replace")
    return next((line.strip() for line in text.splitlines() if line.strip()), "")


def _sniff(head: bytes) -> str | None:
    """The extension of the format ``head`` (a file's first bytes) is in, or None."""
    for suffix, magics in _MAGIC.items():
        if head.startswith(magics):
            return suffix
    if head.startswith(_GZIP):
        return ".gz"
    line = _first_line(head)
    return next((suffix for pattern, suffix in _FIRST_LINES if pattern.match(line)), None)


def wrong_format(path: Path, suffix: str) -> str | None:
    """Why the log ``path`` is not of the format of ``suffix`` (its extension, without a
    ``.gz``), with the fix; None if its start does not say so."""
    if path.suffix.lower() == ".gz" or suffix not in NAMES:   # python-can unpacks a .gz itself
        return None
    head = _head(path)
    if not head:
        return None                   # an empty file is told as such where its frames are counted
    found = _sniff(head)
    if found == ".gz":
        return f"it looks gzip-compressed, not {NAMES[suffix]}: rename it to {path.name}.gz"
    if found is not None and found != suffix:
        return (f"it looks like {NAMES[found]}, not {NAMES[suffix]}: "
                f"rename it to {path.with_suffix(found).name}")
    if suffix in _MAGIC and found != suffix:
        return (f"it is not {NAMES[suffix]} (it does not begin with {_MAGIC[suffix][0].decode()!r}): "
                "check the file and its extension")
    if suffix == ".csv" and found != ".csv":
        return (f"its header is '{_first_line(head)[:60]}', not python-can's CSV header '{CSV_HEADER}': "
                "python-can reads only its own CSV layout")
    return None


def binary_data(path: Path, suffix: str) -> str | None:
    """Why the text log ``path`` (format ``suffix``), of which nothing could be read, is not
    one: it holds binary data.  None for a binary format or a text start."""
    if suffix in _MAGIC or suffix not in NAMES or path.suffix.lower() == ".gz":
        return None
    head = _head(path)
    try:
        head.decode("utf-8")
        text = b"\x00" not in head
    except UnicodeDecodeError as exc:
        text = exc.start >= len(head) - 3     # a character cut at the end of the head
    if text:
        return None
    return (f"it holds binary data, not {NAMES[suffix]}: check the file and its extension "
            f"(the binary logs are {', '.join(_MAGIC)})")
