"""The XCP slave's command processor: one XCP packet in, its response packets out.

Transport-agnostic and free of I/O: a transport (``antishuffle.xcp.transport``) hands every
command packet to ``XcpSlave.handle`` and sends what it returns; the application calls
``XcpSlave.sample`` at each cycle of an event channel and sends the DTOs it returns.  The
memory behind the addresses is the application's (``Memory``): the slave only checks access
rights and sequence, and hands the bytes of each DOWNLOAD to ``Memory.write``, which applies
them or refuses them with an XCP error code.

What this slave offers (CONNECT, GET_COMM_MODE_INFO, GET_DAQ_PROCESSOR_INFO answer so):
byte order Intel, address granularity byte; resources CAL/PAG and DAQ, each protected by
seed & key (``antishuffle.xcp.seed_key``); UPLOAD / SHORT_UPLOAD open to every connected
master; DOWNLOAD and SHORT_DOWNLOAD after UNLOCK of CAL/PAG (no block modes: every DOWNLOAD
is answered, so a refusal names the very packet);
one calibration page (SET_CAL_PAGE / GET_CAL_PAGE accept page 0); dynamic DAQ lists with
prescaler and 4-byte timestamps (1 us), identification field "absolute ODT number", no STIM;
GET_ID for the identification text (0) and the A2L file name (1).  Commands while not
connected are ignored (the XCP rule), except CONNECT.
"""

from __future__ import annotations

import logging
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from antishuffle.xcp import seed_key
from antishuffle.xcp.daq import (
    MODE_RUNNING,
    MODE_SELECTED,
    MODE_TIMESTAMP,
    TIMESTAMP_BYTES,
    DaqLimits,
    DaqTable,
)
from antishuffle.xcp.protocol import (
    PID_ERR,
    PID_RES,
    TIME_UNIT_1MS,
    TIME_UNIT_1US,
    TRANSPORT_VERSION,
    XCP_VERSION,
    Command,
    ErrorCode,
    Resource,
    XcpError,
)

log = logging.getLogger(__name__)

INTERNAL_EXTENSION = 0xFF     # address extension of the slave's own strings (GET_ID, event names)
# The optional commands this slave answers (the A2L lists them as OPTIONAL_CMD).
OPTIONAL_COMMANDS = (
    Command.GET_COMM_MODE_INFO, Command.GET_ID, Command.GET_SEED, Command.UNLOCK, Command.SET_MTA,
    Command.UPLOAD, Command.SHORT_UPLOAD, Command.SHORT_DOWNLOAD, Command.GET_PAG_PROCESSOR_INFO,
    Command.GET_DAQ_CLOCK, Command.GET_DAQ_PROCESSOR_INFO, Command.GET_DAQ_RESOLUTION_INFO,
    Command.GET_DAQ_EVENT_INFO, Command.FREE_DAQ, Command.ALLOC_DAQ, Command.ALLOC_ODT, Command.ALLOC_ODT_ENTRY,
)
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")


class Memory(Protocol):
    """The application's memory behind the XCP addresses."""

    def read(self, address: int, extension: int, length: int) -> bytes:
        """``length`` bytes at ``address``; raise ``XcpError`` (ERR_ACCESS_DENIED) where
        nothing is mapped."""

    def write(self, address: int, extension: int, data: bytes, source: str) -> None:
        """The bytes of one DOWNLOAD; raise ``XcpError`` to refuse them (nothing applied).
        A value may arrive in several DOWNLOADs (a FLOAT64 over CAN: 6 + 2 bytes): the memory
        holds its bytes until it is complete."""

    def reset(self) -> None:
        """A connection began or ended: forget bytes of values not yet complete."""


@dataclass(frozen=True, slots=True)
class EventChannel:
    name: str
    cycle_ms: int           # 0 = sporadic
    priority: int = 0


@dataclass(frozen=True, slots=True)
class SlaveConfig:
    max_cto: int
    max_dto: int
    events: tuple[EventChannel, ...]
    identification: str = "XCP slave"
    a2l_name: str = ""                  # GET_ID type 1: the A2L file name without path or extension
    protected: Resource = Resource.CAL_PAG | Resource.DAQ
    secret: bytes | None = None         # seed & key; None: protected resources never unlock
    max_daq_lists: int = 16
    max_odt_entries: int = 1024


class XcpSlave:
    """The state of one XCP connection and the command processor; thread-safe (one lock)."""

    def __init__(self, config: SlaveConfig, memory: Memory, *, clock_us: Callable[[], int]) -> None:
        if not 8 <= config.max_cto <= 255 or not 8 <= config.max_dto <= 0xFFFF:
            raise ValueError("MAX_CTO must be 8..255 and MAX_DTO 8..65535")
        self.config = config
        self._memory = memory
        self._clock_us = clock_us
        self._lock = threading.Lock()
        self._internal: dict[int, bytes] = {}
        self._strings = {
            0: self._intern(config.identification),
            1: self._intern(config.a2l_name),
        }
        self._event_names = [self._intern(event.name) for event in config.events]
        self._daq = DaqTable(DaqLimits(max_daq_lists=config.max_daq_lists, max_odt_entries=config.max_odt_entries,
                                       max_entry_bytes=min(255, config.max_dto - 1), max_dto=config.max_dto),
                             len(config.events))
        self.connected = False
        self.source = ""             # who is connected (a transport sets it: address, bus)
        self.refused_writes = 0
        self._reset_session()
        self._handlers: dict[int, Callable[[bytes], list[bytes]]] = {
            Command.DISCONNECT: self._disconnect,
            Command.GET_STATUS: self._get_status,
            Command.SYNCH: self._synch,
            Command.GET_COMM_MODE_INFO: self._get_comm_mode_info,
            Command.GET_ID: self._get_id,
            Command.GET_SEED: self._get_seed,
            Command.UNLOCK: self._unlock,
            Command.SET_MTA: self._set_mta,
            Command.UPLOAD: self._upload,
            Command.SHORT_UPLOAD: self._short_upload,
            Command.DOWNLOAD: self._download,
            Command.SHORT_DOWNLOAD: self._short_download,
            Command.SET_CAL_PAGE: self._set_cal_page,
            Command.GET_CAL_PAGE: self._get_cal_page,
            Command.GET_PAG_PROCESSOR_INFO: self._get_pag_processor_info,
            Command.CLEAR_DAQ_LIST: self._clear_daq_list,
            Command.SET_DAQ_PTR: self._set_daq_ptr,
            Command.WRITE_DAQ: self._write_daq,
            Command.SET_DAQ_LIST_MODE: self._set_daq_list_mode,
            Command.GET_DAQ_LIST_MODE: self._get_daq_list_mode,
            Command.START_STOP_DAQ_LIST: self._start_stop_daq_list,
            Command.START_STOP_SYNCH: self._start_stop_synch,
            Command.GET_DAQ_CLOCK: self._get_daq_clock,
            Command.GET_DAQ_PROCESSOR_INFO: self._get_daq_processor_info,
            Command.GET_DAQ_RESOLUTION_INFO: self._get_daq_resolution_info,
            Command.GET_DAQ_EVENT_INFO: self._get_daq_event_info,
            Command.FREE_DAQ: self._free_daq,
            Command.ALLOC_DAQ: self._alloc_daq,
            Command.ALLOC_ODT: self._alloc_odt,
            Command.ALLOC_ODT_ENTRY: self._alloc_odt_entry,
        }

    # -- entry points ----------------------------------------------------------------------
    def handle(self, packet: bytes) -> list[bytes]:
        """The response packets to the command ``packet`` (none while not connected)."""
        if not packet:
            return []
        with self._lock:
            code = packet[0]
            if code == Command.CONNECT:
                return self._connect(packet)
            if not self.connected:
                return []
            handler = self._handlers.get(code)
            try:
                if handler is None:
                    raise XcpError(ErrorCode.ERR_CMD_UNKNOWN, f"command 0x{code:02X}")
                return handler(packet)
            except XcpError as exc:
                if code in (Command.DOWNLOAD, Command.SHORT_DOWNLOAD):
                    self.refused_writes += 1
                log.info("xcp: %s refused: %s", _command_name(code), exc)
                return [bytes([PID_ERR, exc.code])]
            except struct.error:
                return [bytes([PID_ERR, ErrorCode.ERR_CMD_SYNTAX])]
            except Exception:  # noqa: BLE001 - a fault behind a command is a refusal, never a crash
                log.exception("xcp: %s failed", _command_name(code))
                if code in (Command.DOWNLOAD, Command.SHORT_DOWNLOAD):
                    self.refused_writes += 1
                return [bytes([PID_ERR, ErrorCode.ERR_GENERIC])]

    def sample(self, event: int, timestamp_us: int) -> list[bytes]:
        """The DTOs of the DAQ lists running on ``event``, sampled now (call it at the event,
        from the thread that owns the memory's values)."""
        if not self.connected:
            return []
        with self._lock:
            if not self._daq.running:
                return []
            return self._daq.sample(event, timestamp_us, self._read_for_daq)

    @property
    def daq_running(self) -> bool:
        return self._daq.running

    # -- session ---------------------------------------------------------------------------
    def _reset_session(self) -> None:
        self._locked = Resource(self.config.protected)
        self._seed: tuple[int, bytes, int] | None = None     # resource, seed, bytes sent
        self._key: tuple[int, bytes, int] | None = None      # resource, bytes so far, total length
        self._mta = (0, 0)                                   # address, extension
        self._daq.free()
        self._memory.reset()

    def _connect(self, packet: bytes) -> list[bytes]:
        self._reset_session()
        self.connected = True
        available = Resource.CAL_PAG | Resource.DAQ
        comm_mode_basic = 0x80          # OPTIONAL: GET_COMM_MODE_INFO answers; byte order Intel, AG byte
        return [bytes([PID_RES, available, comm_mode_basic, self.config.max_cto])
                + _U16.pack(self.config.max_dto) + bytes([XCP_VERSION, TRANSPORT_VERSION])]

    def _disconnect(self, packet: bytes) -> list[bytes]:
        self._daq.stop_all()
        self._reset_session()
        self.connected = False
        return [bytes([PID_RES])]

    def _get_status(self, packet: bytes) -> list[bytes]:
        session = 0x40 if self._daq.running else 0x00
        return [bytes([PID_RES, session, self._locked, 0]) + _U16.pack(0)]

    def _synch(self, packet: bytes) -> list[bytes]:
        return [bytes([PID_ERR, ErrorCode.ERR_CMD_SYNCH])]

    def _get_comm_mode_info(self, packet: bytes) -> list[bytes]:
        # no block modes: every DOWNLOAD is answered; MAX_BS 0, MIN_ST 0, queue 0, driver 1.0
        return [bytes([PID_RES, 0, 0, 0, 0, 0, 0, 0x10])]

    def _get_id(self, packet: bytes) -> list[bytes]:
        address = self._strings.get(_byte(packet, 1))
        length = len(self._internal[address]) if address is not None else 0
        if address is not None:
            self._mta = (address, INTERNAL_EXTENSION)
        return [bytes([PID_RES, 0, 0, 0]) + _U32.pack(length)]

    # -- seed & key ------------------------------------------------------------------------
    def _get_seed(self, packet: bytes) -> list[bytes]:
        mode, resource = _byte(packet, 1), _byte(packet, 2)
        room = self.config.max_cto - 2
        if mode == 0:
            if resource not in (Resource.CAL_PAG, Resource.DAQ):
                raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"resource 0x{resource:02X}: unlock CAL/PAG or DAQ")
            self._key = None
            if not self._locked & resource:
                self._seed = None
                return [bytes([PID_RES, 0])]     # length 0: already unlocked
            seed = seed_key.new_seed(room)
            self._seed = (resource, seed, 0)
        elif mode == 1:
            if self._seed is None:
                raise XcpError(ErrorCode.ERR_SEQUENCE, "GET_SEED(remaining) without GET_SEED(first part)")
        else:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"GET_SEED mode {mode}")
        resource, seed, sent = self._seed
        part = seed[sent:sent + room]
        self._seed = (resource, seed, sent + len(part))
        return [bytes([PID_RES, len(seed) - sent]) + part]

    def _unlock(self, packet: bytes) -> list[bytes]:
        length = _byte(packet, 1)
        if self._seed is None or self._seed[2] < len(self._seed[1]):
            raise XcpError(ErrorCode.ERR_SEQUENCE, "UNLOCK needs the whole seed first")
        resource, seed, _ = self._seed
        if self._key is None:
            self._key = (resource, b"", length)        # the first UNLOCK gives the total length
        _, received, total = self._key
        remaining = total - len(received)
        if length != remaining:
            raise XcpError(ErrorCode.ERR_SEQUENCE, f"UNLOCK length {length}, {remaining} key bytes expected")
        part = bytes(packet[2:2 + min(remaining, self.config.max_cto - 2)])
        received += part
        if len(received) < total:
            self._key = (resource, received, total)
            return [bytes([PID_RES, self._locked])]
        self._seed = self._key = None
        secret = self.config.secret
        if secret is None or not seed_key.keys_match(seed_key.compute_key(secret, resource, seed), received):
            # the XCP rule: a wrong key ends the session
            self._daq.stop_all()
            self._reset_session()
            self.connected = False
            raise XcpError(ErrorCode.ERR_ACCESS_LOCKED, "wrong key; disconnected")
        self._locked &= ~Resource(resource)
        return [bytes([PID_RES, self._locked])]

    def _require(self, resource: Resource) -> None:
        if self._locked & resource:
            raise XcpError(ErrorCode.ERR_ACCESS_LOCKED, f"{resource.name} is locked: GET_SEED and UNLOCK first")

    # -- memory ----------------------------------------------------------------------------
    def _intern(self, text: str) -> int:
        address = len(self._internal) << 16
        self._internal[address] = text.encode("ascii", "replace")
        return address

    def _read(self, address: int, extension: int, length: int) -> bytes:
        if extension == INTERNAL_EXTENSION:
            base = address & ~0xFFFF
            text = self._internal.get(base)
            offset = address - base
            if text is None or offset + length > len(text):
                raise XcpError(ErrorCode.ERR_ACCESS_DENIED, f"0x{address:08X}:{extension}")
            return text[offset:offset + length]
        data = self._memory.read(address, extension, length)
        if len(data) != length:
            raise XcpError(ErrorCode.ERR_ACCESS_DENIED, f"0x{address:08X}+{length}")
        return data

    def _read_for_daq(self, address: int, extension: int, length: int) -> bytes:
        try:
            return self._read(address, extension, length)
        except XcpError:
            return bytes(length)

    def _set_mta(self, packet: bytes) -> list[bytes]:
        self._mta = (_U32.unpack_from(packet, 4)[0], _byte(packet, 3))
        return [bytes([PID_RES])]

    def _upload_from(self, address: int, extension: int, length: int) -> list[bytes]:
        if not 1 <= length <= self.config.max_cto - 1:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"{length} bytes; at most MAX_CTO - 1 = {self.config.max_cto - 1}")
        data = self._read(address, extension, length)
        self._mta = (address + length, extension)
        return [bytes([PID_RES]) + data]

    def _upload(self, packet: bytes) -> list[bytes]:
        address, extension = self._mta
        return self._upload_from(address, extension, _byte(packet, 1))

    def _short_upload(self, packet: bytes) -> list[bytes]:
        return self._upload_from(_U32.unpack_from(packet, 4)[0], _byte(packet, 3), _byte(packet, 1))

    def _write(self, address: int, extension: int, data: bytes) -> None:
        if extension == INTERNAL_EXTENSION:
            raise XcpError(ErrorCode.ERR_WRITE_PROTECTED, "identification strings are read-only")
        self._memory.write(address, extension, bytes(data), self.source)

    def _download(self, packet: bytes) -> list[bytes]:
        self._require(Resource.CAL_PAG)
        length = _byte(packet, 1)
        if not 1 <= length <= self.config.max_cto - 2:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"DOWNLOAD of {length} bytes; 1..MAX_CTO - 2 = {self.config.max_cto - 2}")
        data = packet[2:2 + length]
        if len(data) < length:
            raise XcpError(ErrorCode.ERR_CMD_SYNTAX, f"DOWNLOAD says {length} bytes, the packet carries {len(data)}")
        address, extension = self._mta
        return self._finish_write(address, extension, bytes(data))

    def _finish_write(self, address: int, extension: int, data: bytes) -> list[bytes]:
        self._write(address, extension, data)
        self._mta = (address + len(data), extension)
        return [bytes([PID_RES])]

    def _short_download(self, packet: bytes) -> list[bytes]:
        self._require(Resource.CAL_PAG)
        length = _byte(packet, 1)
        if not 1 <= length <= self.config.max_cto - 8:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"SHORT_DOWNLOAD of {length} bytes; at most MAX_CTO - 8")
        data = packet[8:8 + length]
        if len(data) < length:
            raise XcpError(ErrorCode.ERR_CMD_SYNTAX, "SHORT_DOWNLOAD packet too short")
        return self._finish_write(_U32.unpack_from(packet, 4)[0], _byte(packet, 3), bytes(data))

    # -- pages (one page: the running values) ------------------------------------------------
    def _set_cal_page(self, packet: bytes) -> list[bytes]:
        self._require(Resource.CAL_PAG)
        if _byte(packet, 2) != 0 or _byte(packet, 3) != 0:
            raise XcpError(ErrorCode.ERR_PAGE_NOT_VALID, "one segment, one page (0)")
        return [bytes([PID_RES])]

    def _get_cal_page(self, packet: bytes) -> list[bytes]:
        if _byte(packet, 2) != 0:
            raise XcpError(ErrorCode.ERR_SEGMENT_NOT_VALID, "one segment (0)")
        return [bytes([PID_RES, 0, 0, 0])]

    def _get_pag_processor_info(self, packet: bytes) -> list[bytes]:
        return [bytes([PID_RES, 1, 0])]

    # -- DAQ -------------------------------------------------------------------------------
    def _daq_write_check(self, address: int, extension: int, size: int) -> None:
        self._read(address, extension, size)

    def _clear_daq_list(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        self._daq.clear(_U16.unpack_from(packet, 2)[0])
        return [bytes([PID_RES])]

    def _set_daq_ptr(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        self._daq.set_pointer(_U16.unpack_from(packet, 2)[0], _byte(packet, 4), _byte(packet, 5))
        return [bytes([PID_RES])]

    def _write_daq(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        if _byte(packet, 1) != 0xFF:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, "bit-wise ODT entries are not supported")
        self._daq.write_entry(_byte(packet, 2), _byte(packet, 3), _U32.unpack_from(packet, 4)[0],
                              self._daq_write_check)
        return [bytes([PID_RES])]

    def _set_daq_list_mode(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        daq, event = _U16.unpack_from(packet, 2)[0], _U16.unpack_from(packet, 4)[0]
        self._daq.set_mode(daq, _byte(packet, 1), event, _byte(packet, 6), _byte(packet, 7))
        return [bytes([PID_RES])]

    def _get_daq_list_mode(self, packet: bytes) -> list[bytes]:
        target = self._daq.mode_of(_U16.unpack_from(packet, 2)[0])
        mode = ((MODE_SELECTED if target.selected else 0) | (MODE_TIMESTAMP if target.timestamp else 0)
                | (MODE_RUNNING if target.running else 0))
        return [bytes([PID_RES, mode, 0, 0]) + _U16.pack(target.event) + bytes([target.prescaler, target.priority])]

    def _start_stop_daq_list(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        first_pid = self._daq.start_stop(_U16.unpack_from(packet, 2)[0], _byte(packet, 1))
        return [bytes([PID_RES, first_pid])]

    def _start_stop_synch(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        self._daq.start_stop_synch(_byte(packet, 1))
        return [bytes([PID_RES])]

    def _get_daq_clock(self, packet: bytes) -> list[bytes]:
        return [bytes([PID_RES, 0, 0, 0]) + _U32.pack(self._clock_us() & 0xFFFFFFFF)]

    def _get_daq_processor_info(self, packet: bytes) -> list[bytes]:
        properties = 0x01 | 0x02 | 0x10    # dynamic, prescaler, timestamps
        key_byte = 0x00                     # absolute ODT number, address extension free, default optimisation
        return [bytes([PID_RES, properties]) + _U16.pack(self.config.max_daq_lists)
                + _U16.pack(len(self.config.events)) + bytes([0, key_byte])]

    def _get_daq_resolution_info(self, packet: bytes) -> list[bytes]:
        timestamp_mode = (TIME_UNIT_1US << 4) | TIMESTAMP_BYTES     # selectable (not fixed), DWORD, 1 us
        max_entry = min(255, self.config.max_dto - 1)
        return [bytes([PID_RES, 1, max_entry, 1, 0, timestamp_mode]) + _U16.pack(1)]

    def _get_daq_event_info(self, packet: bytes) -> list[bytes]:
        number = _U16.unpack_from(packet, 2)[0]
        if not 0 <= number < len(self.config.events):
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"event channel {number}")
        event = self.config.events[number]
        properties = 0x04 | 0x80            # DAQ, consistency per event channel
        name_address = self._event_names[number]
        self._mta = (name_address, INTERNAL_EXTENSION)
        return [bytes([PID_RES, properties, 0xFF, len(self._internal[name_address]), event.cycle_ms & 0xFF,
                       TIME_UNIT_1MS, event.priority])]

    def _free_daq(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        self._daq.free()
        return [bytes([PID_RES])]

    def _alloc_daq(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        self._daq.alloc_daq(_U16.unpack_from(packet, 2)[0])
        return [bytes([PID_RES])]

    def _alloc_odt(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        self._daq.alloc_odt(_U16.unpack_from(packet, 2)[0], _byte(packet, 4))
        return [bytes([PID_RES])]

    def _alloc_odt_entry(self, packet: bytes) -> list[bytes]:
        self._require(Resource.DAQ)
        self._daq.alloc_odt_entry(_U16.unpack_from(packet, 2)[0], _byte(packet, 4), _byte(packet, 5))
        return [bytes([PID_RES])]


def _byte(packet: bytes, index: int) -> int:
    if index >= len(packet):
        raise struct.error("packet too short")
    return packet[index]


def _command_name(code: int) -> str:
    try:
        return Command(code).name
    except ValueError:
        return f"command 0x{code:02X}"


__all__ = ["EventChannel", "INTERNAL_EXTENSION", "Memory", "OPTIONAL_COMMANDS", "SlaveConfig", "XcpSlave"]
