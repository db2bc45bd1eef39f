"""AUTOSAR E2E protection of the bus frames, through the ``autosar-e2e`` library.

The maintained library (module ``e2e``) computes every CRC: none is computed here.

Which profile protects a message, and with which data ID, is data: the DBC message
attributes ``E2EProfile`` (``NONE``, ``P01``, ``P02``), ``E2EDataID`` (profile 1, 16 bit)
and ``E2EDataIDList`` (profile 2: 32 hex digits = 16 bytes, one per counter value).
``e2e_table(database)`` turns them into one ``E2EConfig`` per message name, and
``PROFILES`` maps a profile name to its library calls; nothing branches on a profile.

Frame layout common to both profiles (the library's fixed layout, offset 0):
byte 0 is the CRC-8 (signal ``CRC``), the low nibble of byte 1 is the alive counter
(signal ``AliveCounter``). The CRC covers the data ID and the other bytes of the frame,
including the upper nibble of byte 1.

Profile 1 uses data ID mode BOTH (both bytes of the data ID enter the CRC); its counter
runs 0..14 (15 is invalid: the library's profile 1 check refuses it whatever the CRC,
and the DBC range of ``AliveCounter`` is 0..14). Profile 2 runs its counter 0..15.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import e2e.p01
import e2e.p02
from cantools.database.can import Database, Message

from antishuffle.bus.dbc import message_attribute

CRC_SIGNAL = "CRC"
"""Name of the CRC signal in every protected message (byte 0)."""
COUNTER_SIGNAL = "AliveCounter"
"""Name of the alive-counter signal in every protected message (byte 1, bits 0..3)."""
CRC_START_BIT = 0
CRC_LENGTH_BITS = 8
COUNTER_START_BIT = 8
COUNTER_LENGTH_BITS = 4


@dataclass(frozen=True)
class E2EConfig:
    """E2E parameters of one message.

    Attributes:
        profile: key of ``PROFILES`` (``"P01"`` or ``"P02"``).
        length_bytes: frame length covered by the CRC (the DBC length).
        data_id: profile 1 data ID, 0..0xFFFF.
        data_id_list: profile 2 data ID list, 16 bytes.
    """

    profile: str
    length_bytes: int
    data_id: int = 0
    data_id_list: bytes = b""

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"unknown E2E profile {self.profile!r}; known: {sorted(PROFILES)}")
        if not 2 <= self.length_bytes <= 8:
            raise ValueError(f"E2E length must be 2..8 bytes, got {self.length_bytes}")
        if not 0 <= self.data_id <= 0xFFFF:
            raise ValueError(f"E2E data ID must be 0..0xFFFF, got {self.data_id}")
        if self.profile == "P02" and len(self.data_id_list) != 16:
            raise ValueError(
                f"profile 2 needs a 16-byte data ID list, got {len(self.data_id_list)} bytes")

    @property
    def counter_modulus(self) -> int:
        """Number of counter values: the counter wraps from ``counter_modulus - 1`` to 0."""
        return PROFILES[self.profile].counter_modulus


@dataclass(frozen=True)
class E2EProfile:
    """How one profile is applied: its counter range and its library calls.

    ``protect(frame, config)`` writes the CRC into ``frame`` (a bytearray) in place,
    leaving the counter as it is; ``check(frame, config)`` says whether the CRC matches.
    """

    counter_modulus: int
    protect: Callable[[bytearray, E2EConfig], None]
    check: Callable[[bytearray, E2EConfig], bool]


PROFILES: Mapping[str, E2EProfile] = MappingProxyType({
    "P01": E2EProfile(
        counter_modulus=15,
        protect=lambda frame, config: e2e.p01.e2e_p01_protect(
            frame, config.data_id, data_id_mode=e2e.p01.E2E_P01_DATAID_BOTH,
            length=config.length_bytes, increment_counter=False,
        ),
        check=lambda frame, config: e2e.p01.e2e_p01_check(
            frame, config.data_id, data_id_mode=e2e.p01.E2E_P01_DATAID_BOTH,
            length=config.length_bytes,
        ),
    ),
    "P02": E2EProfile(
        counter_modulus=16,
        protect=lambda frame, config: e2e.p02.e2e_p02_protect(
            frame, config.data_id_list, length=config.length_bytes, increment_counter=False,
        ),
        check=lambda frame, config: e2e.p02.e2e_p02_check(
            frame, config.data_id_list, length=config.length_bytes,
        ),
    ),
})


def protect(frame: bytearray, config: E2EConfig) -> None:
    """Write the CRC of ``frame`` (byte 0) in place; the counter must already be set."""
    PROFILES[config.profile].protect(frame, config)


def check(frame: bytes | bytearray, config: E2EConfig) -> bool:
    """True if ``frame`` has exactly ``config.length_bytes`` bytes and a matching CRC.

    Never raises for a frame of any length; ``frame`` is not modified.
    """
    if len(frame) != config.length_bytes:
        return False
    return PROFILES[config.profile].check(bytearray(frame), config)


def check_layout(message: Message) -> None:
    """Raise ``ValueError`` unless ``message`` has the library's layout: an unsigned
    ``CRC`` in byte 0 and an unsigned ``AliveCounter`` in bits 0..3 of byte 1."""
    expected = {CRC_SIGNAL: (CRC_START_BIT, CRC_LENGTH_BITS),
                COUNTER_SIGNAL: (COUNTER_START_BIT, COUNTER_LENGTH_BITS)}
    for signal_name, (start_bit, length_bits) in expected.items():
        try:
            signal = message.get_signal_by_name(signal_name)
        except KeyError:
            raise ValueError(f"{message.name} has no {signal_name} signal") from None
        if (signal.start, signal.length, signal.byte_order, signal.is_signed,
                signal.scale, signal.offset) != (start_bit, length_bits, "little_endian",
                                                 False, 1, 0):
            raise ValueError(
                f"{message.name}.{signal_name} must be unsigned, little-endian, scale 1, "
                f"offset 0, at start bit {start_bit} with {length_bits} bits"
            )


def e2e_table(database: Database) -> dict[str, E2EConfig]:
    """The E2E configuration of every protected message of ``database``, by message name,
    read from the DBC attributes; messages with ``E2EProfile`` ``NONE`` are left out."""
    table: dict[str, E2EConfig] = {}
    for message in database.messages:
        profile = message_attribute(database, message, "E2EProfile")
        if profile == "NONE":
            continue
        table[message.name] = E2EConfig(
            profile=profile,
            length_bytes=message.length,
            data_id=int(message_attribute(database, message, "E2EDataID")),
            data_id_list=bytes.fromhex(message_attribute(database, message, "E2EDataIDList")),
        )
    return table
