"""Fixtures shared by the bus-layer tests.

The frame builders are fixtures (not importable helpers) so that these tests do not
depend on how pytest puts test directories on ``sys.path``. ``raw_frame`` builds frames
without ``MessageCodec`` (cantools and the E2E library directly), so a test can set any
counter or raw value, including invalid ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from types import MappingProxyType

import pytest
from cantools.database.can import Database, Message

from antishuffle.bus import e2e
from antishuffle.bus.codec import MessageCodec
from antishuffle.bus.dbc import load_database

_NOMINAL_VALUES = MappingProxyType({
    "EMS_EngineData": {"EngineSpeed": 2190.25, "DriverDemandTorque": 90.0, "ActualTorque": -12.5},
    "ESC_WheelSpeedRear": {"WheelSpeedRL": 16.665, "WheelSpeedRR": 16.67},
    "ESC_WheelSpeedFront": {"WheelSpeedFL": 16.9, "WheelSpeedFR": 17.005},
    "ASC_TorqueComp": {"Mode": 1, "Active": 1, "TorqueComp": -37.25},
    "ASC_Status": {"RoadClass": 2, "SlopeEstimate": 17.03, "FaultFlags": 0x0210,
                   "OverrunCount": 3},
})

RawFrame = Callable[..., bytes]


@pytest.fixture(scope="session")
def database() -> Database:
    return load_database()


@pytest.fixture
def codec(database: Database) -> MessageCodec:
    return MessageCodec(database)


@pytest.fixture(scope="session")
def nominal_values() -> Mapping[str, Mapping[str, float]]:
    """One plausible, exactly representable set of physical values per message."""
    return _NOMINAL_VALUES


@pytest.fixture(scope="session")
def raw_frame(database: Database) -> RawFrame:
    """``raw_frame(message_name, raw_values, *, counter, crc_ok=True) -> bytes``.

    Signals missing from ``raw_values`` are 0; the CRC is correct unless ``crc_ok`` is
    False (then byte 0 is inverted).
    """
    table = e2e.e2e_table(database)

    def build(message_name: str, raw_values: Mapping[str, int], *, counter: int,
              crc_ok: bool = True) -> bytes:
        message = database.get_message_by_name(message_name)
        raws = {signal.name: 0 for signal in message.signals}
        raws.update(raw_values)
        raws[e2e.COUNTER_SIGNAL] = counter
        frame = bytearray(message.encode(raws, scaling=False, padding=False, strict=False))
        e2e.protect(frame, table[message_name])
        if not crc_ok:
            frame[0] ^= 0xFF
        return bytes(frame)

    return build


@pytest.fixture(scope="session")
def physical_frame(database: Database, raw_frame: RawFrame) -> RawFrame:
    """``physical_frame(message_name, values, *, counter) -> bytes``: a correct frame
    from physical values with a chosen counter."""

    def build(message_name: str, values: Mapping[str, float], *, counter: int) -> bytes:
        message = database.get_message_by_name(message_name)
        raws = {}
        for name, value in values.items():
            signal = message.get_signal_by_name(name)
            raws[name] = round((value - signal.offset) / signal.scale)
        return raw_frame(message_name, raws, counter=counter)

    return build


def _in_dbc_range(message: Message, signal_name: str, value: float) -> bool:
    signal = message.get_signal_by_name(signal_name)
    slack = abs(signal.scale) * 1e-6
    return math.isfinite(value) and signal.minimum - slack <= value <= signal.maximum + slack


@pytest.fixture(scope="session")
def in_dbc_range() -> Callable[[Message, str, float], bool]:
    """``in_dbc_range(message, signal_name, value)``: within the DBC min..max (1e-6
    scale steps of slack), computed from the DBC, independently of the codec."""
    return _in_dbc_range
