"""Convert a bus log between formats: BLF, ASC, candump (.log), TRC, CSV, MF4.

The format of IN and of OUT comes from the extension; every frame is copied in file order
with its timestamp, identifier, data, direction and channel, as far as the output format
keeps them (TRC stores no remote, FD or error frames; candump no direction: the summary
says how many frames were read and written, and why any were left out).  An MF4 output
gets the bus contract attached (``--dbc``, default the project's DBC), so that asammdf's
``extract_bus_logging`` decodes it without another file.  A damaged input (a truncated BLF, a
garbled line) is reported with file and position; the frames read before it are still
written, and the command exits 1.  An input without any CAN frame is an error (exit 2),
and nothing is written; so is an input whose content is of another format than its
extension says (a BLF named .asc: rename it), or a CSV of another layout than python-can's.  A signal while OUT is written ends the copy there: OUT is closed
(readable) with the frames written so far, and the command says so (exit 128 + the signal);
a signal while IN is still read ends it with nothing written, and says that.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from can.io.logger import MESSAGE_WRITERS
from can.io.player import MESSAGE_READERS

from antishuffle.bus import load_user_database
from antishuffle.buslog import MissingExtraError, log_suffix, log_writer, need_asammdf
from antishuffle.errors import UnusableFileError
from antishuffle.outputs import check_outputs
from antishuffle.shutdown import StoppedBySignal, raise_on_signals, stop_on_signals
from antishuffle.timing.loading import FrameLog, LogReadError, load_log, python_can_warnings, require_frames


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", type=Path, metavar="IN", help="the log to read (.blf .asc .log .trc .csv .mf4)")
    parser.add_argument("output", type=Path, metavar="OUT", help="the log to write; its extension picks the format")
    parser.add_argument("--dbc", type=Path, default=None,
                        help="DBC to attach to an MF4 output (default: the project's dbc/antishuffle.dbc)")
    parser.add_argument("--force", action="store_true", help="overwrite OUT if it exists")


def _check_extension(path: Path, table, what: str) -> str | None:
    suffix = log_suffix(path)         # x.log.gz: python-can reads and writes it through gzip
    if suffix not in table:
        known = ", ".join(sorted(s for s in table if s != ".db"))
        return f"{path}: no {what} for '{suffix or 'no extension'}'; use one of {known} (optionally .gz)"
    return None


def run(args: argparse.Namespace) -> int:
    try:
        return _convert(args)
    except UnusableFileError as exc:     # this command's own prefix, as its other errors
        print(f"antishuffle convert: {exc}", file=sys.stderr)
        return 2


def _read(src: Path) -> tuple[FrameLog, LogReadError | None]:
    """IN's frames and its damage (None if whole).  Its reader checks no stop flag, and
    nothing is written yet: a signal ends the command here (``StoppedBySignal``)."""
    with raise_on_signals():
        try:
            return load_log(src), None
        except LogReadError as exc:
            return exc.partial, exc


def _convert(args: argparse.Namespace) -> int:
    src, dst = args.input, args.output
    for problem in (_check_extension(src, MESSAGE_READERS, "reader"), _check_extension(dst, MESSAGE_WRITERS, "writer")):
        if problem:
            print(f"antishuffle convert: {problem}", file=sys.stderr)
            return 2
    check_outputs({"IN": src, "--dbc": args.dbc}, {"OUT": dst})
    if dst.exists() and not args.force:
        print(f"antishuffle convert: {dst} exists (--force overwrites it)", file=sys.stderr)
        return 2
    if args.dbc is not None:
        load_user_database(args.dbc)     # the attachment must be a DBC that decodes the MF4
    try:
        need_asammdf(src)
        need_asammdf(dst)
    except MissingExtraError as exc:
        print(f"antishuffle convert: {exc}", file=sys.stderr)
        return 2
    try:
        log, damage = _read(src)
    except (FileNotFoundError, ValueError) as exc:
        print(f"antishuffle convert: {exc}", file=sys.stderr)
        return 2
    except StoppedBySignal as stopped:
        print(f"antishuffle convert: {stopped} while reading {src}: nothing written to {dst}", file=sys.stderr)
        return 128 + stopped.signal
    frames = require_frames(log, src, damage).messages
    if damage is not None:
        print(f"antishuffle convert: {damage}; writing the {damage.frames_read} frames read before it", file=sys.stderr)
    dst.parent.mkdir(parents=True, exist_ok=True)
    written = 0
    # from the first byte of OUT on, a signal ends the copy and the writer still finalizes
    # OUT (a BLF's header, an ASC's trigger block); before it, nothing is lost by the default
    # python-can's writers drop what their format cannot hold (TRC: remote, FD and error
    # frames) with a warning per frame: counted here, said once
    with stop_on_signals() as stop, python_can_warnings(lambda: "") as dropped:
        writer = log_writer(dst, args.dbc, start_s=min(m.timestamp for m in frames))
        try:
            for msg in frames:
                if stop.is_set():
                    break
                warned = len(dropped.found)
                writer.on_message_received(msg)
                written += len(dropped.found) == warned
        finally:
            writer.stop()
    if stop.signal is not None:
        print(f"antishuffle convert: stopped by {stop.signal.name}: {dst} is partial, {written} of "
              f"{len(frames)} frames written (closed, readable)", file=sys.stderr)
        return 128 + stop.signal
    extra = " (DBC attached)" if dst.suffix.lower() == ".mf4" else ""
    reasons = Counter(text for _, text in dropped.found)
    left_out = "; ".join(f"{count} x '{text}'" for text, count in reasons.items())
    print(f"antishuffle convert: {len(frames)} frames read from {src}, {written} written to {dst}{extra}"
          + (f"; not written: {left_out}" if left_out else ""))
    return 1 if damage is not None else 0
