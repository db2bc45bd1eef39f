"""Writing bus logs: python-can's writer for the file's extension, and MF4 with the bus
contract attached.

An MF4 log (ASAM MDF 4, written by python-can's ``MF4Writer`` through ``asammdf``) holds the
raw frames as the ASAM bus-logging channels ``CAN_DataFrame``; ``log_writer`` embeds the DBC
(``antishuffle.dbc``) as the attachment those channels reference, so the file carries what
decodes it: asammdf's ``extract_bus_logging`` with ``mf4_dbc`` gives the physical signals.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import can

from antishuffle import deferred_mf4
from antishuffle.bus.dbc import find_dbc_path


class MissingExtraError(RuntimeError):
    """An optional package is missing; the message names the install command."""


def _log_suffix(path: Path) -> str:
    suffixes = [s.lower() for s in path.suffixes]
    return suffixes[-2] if len(suffixes) >= 2 and suffixes[-1] == ".gz" else path.suffix.lower()


def need_asammdf(path: Path) -> None:
    if _log_suffix(Path(path)) != ".mf4":
        return
    deferred_mf4.load()   # a service defers asammdf until an MF4 is asked for
    if importlib.util.find_spec("asammdf") is None:
        raise MissingExtraError(f"{path}: MF4 needs asammdf: pip install 'antishuffle[mf4]'")


def log_writer(path: Path, dbc_path: Path | None = None) -> can.Listener:
    """The writer for ``path`` (format by extension); an ``.mf4`` gets ``dbc_path`` (default:
    the project's DBC) embedded, referenced by its CAN channels (python-can's MF4Writer does
    that given the database).  Call ``stop()`` to finish it."""
    path = Path(path)
    need_asammdf(path)
    if path.suffix.lower() == ".mf4":
        return can.Logger(str(path), database=str(Path(dbc_path) if dbc_path else find_dbc_path()))
    return can.Logger(str(path))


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


__all__ = ["MissingExtraError", "log_writer", "mf4_dbc", "need_asammdf"]
