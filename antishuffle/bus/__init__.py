"""The bus layer both services use: the DBC contract, E2E, codec, receive monitor, bus opening.

    dbc.py         locate and load the DBC (strict); the README's frame/signal table
    contract.py    what both nodes read the same way: message names, the rpm conversion,
                   the road classes of ASC_Status, the period (the DBC's cycle time)
    e2e.py         AUTOSAR E2E profile table and protect/check through ``autosar-e2e``
    codec.py       ``MessageCodec``: encode by name (counter and CRC filled), decode to
                   a ``DecodeResult`` with a ``FrameStatus`` (never raises)
    layout.py      ``FrameLayout``: a message's bit layout, precomputed (the codec's fast path)
    monitor.py     ``ReceiveMonitor``: validity, timeouts, counters, error counts
    interfaces.py  ``open_bus(cfg)`` for socketcan, udp_multicast and virtual
    node.py        ``NodeBus``: a node's bus and its frame log, every frame once, one clock
    enums.py       ``AscMode``, ``RoadClass``, ``FaultFlag`` mirrors of the DBC
"""

from antishuffle.bus.codec import (
    CodecError,
    DecodeResult,
    EncodedFrame,
    FrameStatus,
    MessageCodec,
    SignalRange,
    SignalRangeError,
    SignalSetError,
    UnknownMessageError,
)
from antishuffle.bus.dbc import find_dbc_path, load_database, load_user_database, markdown_table
from antishuffle.bus.enums import AscMode, FaultFlag, RoadClass
from antishuffle.bus.interfaces import (
    BusConfigError,
    NamespaceError,
    exact_id_filters,
    open_bus,
    require_loopback_only_namespace,
)
from antishuffle.bus.monitor import MessageStatus, ReceiveMonitor

__all__ = [
    "AscMode",
    "BusConfigError",
    "CodecError",
    "DecodeResult",
    "EncodedFrame",
    "FaultFlag",
    "FrameStatus",
    "MessageCodec",
    "MessageStatus",
    "NamespaceError",
    "ReceiveMonitor",
    "RoadClass",
    "SignalRange",
    "SignalRangeError",
    "SignalSetError",
    "UnknownMessageError",
    "exact_id_filters",
    "find_dbc_path",
    "load_database",
    "load_user_database",
    "markdown_table",
    "open_bus",
    "require_loopback_only_namespace",
]
