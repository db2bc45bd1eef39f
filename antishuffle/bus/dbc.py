"""Locate and load the bus contract (``antishuffle.dbc``) and describe it.

The DBC is the single source of frame ids, layouts, scaling, ranges, cycle times and
E2E parameters. It is always loaded with ``strict=True`` (overlapping signals or
signals that do not fit their frame are errors). Nothing here caches the database:
each service loads it once at start-up and passes it on.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cantools
from cantools.database.can import Database, Message

from antishuffle.errors import UnusableFileError

DBC_FILE_NAME = "antishuffle.dbc"


def dbc_search_paths() -> tuple[Path, ...]:
    """Where ``load_database()`` looks for the DBC, in order.

    1. the package data of an installed wheel: ``antishuffle/_data/dbc/``;
    2. the repository of a source checkout: ``<repo>/dbc/``.
    """
    here = Path(__file__).resolve()
    package_data = here.parents[1] / "_data" / "dbc" / DBC_FILE_NAME
    repository = here.parents[2] / "dbc" / DBC_FILE_NAME
    return (package_data, repository)


def find_dbc_path() -> Path:
    """The first existing path of ``dbc_search_paths()``; ``FileNotFoundError`` if none."""
    candidates = dbc_search_paths()
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    tried = ", ".join(str(candidate) for candidate in candidates)
    raise FileNotFoundError(f"{DBC_FILE_NAME} not found; tried: {tried}")


def load_database(path: str | os.PathLike[str] | None = None) -> Database:
    """Load the DBC strictly: ``path`` if given, else the file ``find_dbc_path()`` finds."""
    dbc_path = Path(path) if path is not None else find_dbc_path()
    database = cantools.database.load_file(dbc_path, database_format="dbc", strict=True)
    if not isinstance(database, Database):
        raise TypeError(f"{dbc_path} is not a CAN database")
    return database


def load_user_database(path: str | os.PathLike[str]) -> Database:
    """``load_database(path)`` for a DBC the user named (``--dbc``): a missing or malformed
    file is an ``UnusableFileError``, one line, instead of cantools' traceback."""
    try:
        return load_database(path)
    except FileNotFoundError:
        raise UnusableFileError(f"{path}: no such DBC file") from None
    except (OSError, ValueError, TypeError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UnusableFileError(f"{path}: not a DBC file cantools can load ({first}); "
                                "give --dbc a DBC file") from None


def message_attribute(database: Database, message: Message, name: str) -> Any:
    """The value of the message attribute ``name`` (a ``BA_ ... BO_`` line), falling back
    to the attribute's default (``BA_DEF_DEF_``); ENUM values are returned by name.
    ``KeyError`` if the DBC does not define the attribute."""
    definition = database.dbc.attribute_definitions[name]
    attribute = message.dbc.attributes.get(name) if message.dbc is not None else None
    value = attribute.value if attribute is not None else definition.default_value
    if definition.type_name == "ENUM" and isinstance(value, int):
        return definition.choices[value]
    return value


XCP_ROLE_ATTRIBUTE = "XcpRole"   # NONE (signal message), CMD (master -> slave), RES (slave -> master)


def xcp_role(database: Database, message: Message) -> str:
    """``CMD`` or ``RES`` for the frames that carry XCP on CAN, ``NONE`` for signal messages
    (also when the DBC does not define the attribute)."""
    if XCP_ROLE_ATTRIBUTE not in database.dbc.attribute_definitions:
        return "NONE"
    return str(message_attribute(database, message, XCP_ROLE_ATTRIBUTE))


def signal_messages(database: Database) -> list[Message]:
    """The messages that carry signals (E2E-protected, encoded by the codec), without the
    XCP transport frames, in frame-id order."""
    return sorted((m for m in database.messages if xcp_role(database, m) == "NONE"), key=lambda m: m.frame_id)


def xcp_frame_ids(database: Database) -> tuple[int, int]:
    """(command id, response id) of XCP on CAN, from the frames with XcpRole CMD and RES."""
    ids = {xcp_role(database, m): m.frame_id for m in database.messages}
    try:
        return ids["CMD"], ids["RES"]
    except KeyError:
        raise ValueError(f"the DBC has no frames with {XCP_ROLE_ATTRIBUTE} CMD and RES (XCP on CAN)") from None


def messages_sent_by(database: Database, node: str) -> list[Message]:
    """The signal messages whose sender is ``node``, in frame-id order."""
    return [message for message in signal_messages(database) if node in message.senders]


def messages_received_by(database: Database, node: str) -> list[Message]:
    """The signal messages with at least one signal received by ``node``, in frame-id order."""
    return [message for message in signal_messages(database) if node in message.receivers]


def _number(value: float | None) -> str:
    return "" if value is None else f"{value:g}"


def _row(cells: Iterable[object]) -> str:
    return "| " + " | ".join(str(cell) for cell in cells) + " |"


def markdown_table(database: Database) -> str:
    """A Markdown table of every frame and signal, for the README.

    One row per signal, in frame-id order; the frame columns are filled on the first
    row of each frame only. Start bits follow the DBC (Intel) numbering.
    """
    header = (
        "id", "message", "sender", "receivers", "cycle [ms]", "DLC", "E2E",
        "signal", "start bit", "length", "signed", "scale", "offset", "min", "max", "unit",
    )
    lines = [_row(header), _row("---" for _ in header)]
    for message in sorted(database.messages, key=lambda message: message.frame_id):
        e2e_profile = message_attribute(database, message, "E2EProfile")
        role = xcp_role(database, message)
        e2e = (f"none (XCP {role})" if role != "NONE" else "" if e2e_profile == "NONE" else
               f"{e2e_profile} 0x{message_attribute(database, message, 'E2EDataID'):04X}")
        frame_cells = (
            f"0x{message.frame_id:03X}",
            message.name,
            ", ".join(message.senders),
            ", ".join(sorted(message.receivers)),
            "event" if not message.cycle_time else message.cycle_time,
            message.length,
            e2e,
        )
        for index, signal in enumerate(sorted(message.signals, key=lambda signal: signal.start)):
            cells = frame_cells if index == 0 else ("",) * len(frame_cells)
            lines.append(_row((
                *cells,
                signal.name,
                signal.start,
                signal.length,
                "yes" if signal.is_signed else "no",
                _number(signal.scale),
                _number(signal.offset),
                _number(signal.minimum),
                _number(signal.maximum),
                signal.unit or "",
            )))
    return "\n".join(lines) + "\n"
