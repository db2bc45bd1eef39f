"""Dynamic DAQ lists of the XCP slave: allocation, ODT entries, and the data packets (DTOs)
one event produces.

A DAQ list is a list of ODTs (object descriptor tables); an ODT is a list of entries
(address, extension, size); at each cycle of its event channel a running list samples every
entry of every ODT and sends one DTO per ODT::

    [PID][timestamp, first ODT only, when the list has timestamps][entry bytes ...]

with PID the absolute ODT number (identification field "absolute ODT number"): the lists'
ODTs are numbered in list order from 0.  Allocation follows the XCP sequence FREE_DAQ ->
ALLOC_DAQ -> ALLOC_ODT -> ALLOC_ODT_ENTRY; anything else is ``ERR_SEQUENCE``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from antishuffle.xcp.protocol import MAX_DAQ_PID, ErrorCode, XcpError

TIMESTAMP_BYTES = 4   # DWORD timestamps, unit 1 us

# SET_DAQ_LIST_MODE / GET_DAQ_LIST_MODE mode bits
MODE_SELECTED = 0x01
MODE_DIRECTION_STIM = 0x02
MODE_TIMESTAMP = 0x10
MODE_PID_OFF = 0x20
MODE_RUNNING = 0x40

_TIMESTAMP = struct.Struct("<I")


@dataclass(slots=True)
class OdtEntry:
    address: int = 0
    extension: int = 0
    size: int = 0          # 0 = not written yet


@dataclass(slots=True)
class DaqList:
    odts: list[list[OdtEntry]] = field(default_factory=list)
    event: int = 0
    prescaler: int = 1
    priority: int = 0
    timestamp: bool = False
    selected: bool = False
    running: bool = False
    mode_set: bool = False
    first_pid: int = 0
    _countdown: int = 0


@dataclass(frozen=True, slots=True)
class DaqLimits:
    max_daq_lists: int = 16
    max_odt_entries: int = 1024     # over all lists
    max_entry_bytes: int = 8
    max_dto: int = 8


class DaqTable:
    """The DAQ configuration of one XCP connection; not thread-safe (the slave locks)."""

    def __init__(self, limits: DaqLimits, event_count: int) -> None:
        self.limits = limits
        self.event_count = event_count
        self.lists: list[DaqList] = []
        self._stage = "free"        # free -> daq -> odt -> entry
        self._pointer: tuple[int, int, int] | None = None
        self.dropped_dtos = 0

    # -- allocation ------------------------------------------------------------------------
    def free(self) -> None:
        self.lists = []
        self._stage = "free"
        self._pointer = None

    def alloc_daq(self, count: int) -> None:
        if self._stage != "free":
            raise XcpError(ErrorCode.ERR_SEQUENCE, "ALLOC_DAQ must follow FREE_DAQ")
        if count > self.limits.max_daq_lists:
            raise XcpError(ErrorCode.ERR_MEMORY_OVERFLOW, f"{count} DAQ lists, at most {self.limits.max_daq_lists}")
        self.lists = [DaqList() for _ in range(count)]
        self._stage = "daq"

    def alloc_odt(self, daq: int, count: int) -> None:
        if self._stage not in ("daq", "odt"):
            raise XcpError(ErrorCode.ERR_SEQUENCE, "ALLOC_ODT must follow ALLOC_DAQ")
        target = self._list(daq)
        if target.odts:
            raise XcpError(ErrorCode.ERR_SEQUENCE, f"DAQ list {daq} already has ODTs")
        if sum(len(d.odts) for d in self.lists) + count > MAX_DAQ_PID + 1:
            raise XcpError(ErrorCode.ERR_MEMORY_OVERFLOW, "more ODTs than packet identifiers")
        target.odts = [[] for _ in range(count)]
        self._stage = "odt"

    def alloc_odt_entry(self, daq: int, odt: int, count: int) -> None:
        if self._stage not in ("odt", "entry"):
            raise XcpError(ErrorCode.ERR_SEQUENCE, "ALLOC_ODT_ENTRY must follow ALLOC_ODT")
        target = self._odt(daq, odt)
        if target:
            raise XcpError(ErrorCode.ERR_SEQUENCE, f"ODT {odt} of DAQ list {daq} already has entries")
        used = sum(len(o) for d in self.lists for o in d.odts)
        if used + count > self.limits.max_odt_entries:
            raise XcpError(ErrorCode.ERR_MEMORY_OVERFLOW, f"more than {self.limits.max_odt_entries} ODT entries")
        target.extend(OdtEntry() for _ in range(count))
        self._stage = "entry"

    # -- configuration ---------------------------------------------------------------------
    def set_pointer(self, daq: int, odt: int, entry: int) -> None:
        entries = self._odt(daq, odt)
        if not 0 <= entry < len(entries):
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"ODT {odt} of DAQ list {daq} has {len(entries)} entries")
        if self._list(daq).running:
            raise XcpError(ErrorCode.ERR_DAQ_ACTIVE, f"DAQ list {daq} is running")
        self._pointer = (daq, odt, entry)

    def write_entry(self, size: int, extension: int, address: int, readable: Callable[[int, int, int], None]) -> None:
        """WRITE_DAQ: the entry at the pointer; the pointer moves to the next entry.
        ``readable(address, extension, size)`` raises ``XcpError`` for memory DAQ cannot read."""
        if self._pointer is None:
            raise XcpError(ErrorCode.ERR_SEQUENCE, "WRITE_DAQ needs SET_DAQ_PTR first")
        daq, odt, entry = self._pointer
        if not 1 <= size <= self.limits.max_entry_bytes:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"entry size {size}, 1..{self.limits.max_entry_bytes}")
        readable(address, extension, size)
        entries = self._odt(daq, odt)
        if entry >= len(entries):
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, "the DAQ pointer is past the last entry of its ODT")
        entries[entry] = OdtEntry(address, extension, size)
        self._pointer = (daq, odt, entry + 1)

    def set_mode(self, daq: int, mode: int, event: int, prescaler: int, priority: int) -> None:
        target = self._list(daq)
        if target.running:
            raise XcpError(ErrorCode.ERR_DAQ_ACTIVE, f"DAQ list {daq} is running")
        if mode & (MODE_DIRECTION_STIM | MODE_PID_OFF):
            raise XcpError(ErrorCode.ERR_MODE_NOT_VALID, "STIM and PID_OFF are not supported")
        if not 0 <= event < self.event_count:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"event channel {event}; this slave has {self.event_count}")
        if prescaler < 1:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, "prescaler must be >= 1")
        target.event, target.prescaler, target.priority = event, prescaler, priority
        target.timestamp = bool(mode & MODE_TIMESTAMP)
        target.mode_set = True

    def mode_of(self, daq: int) -> DaqList:
        return self._list(daq)

    def clear(self, daq: int) -> None:
        target = self._list(daq)
        target.running = target.selected = False
        for entries in target.odts:
            for index in range(len(entries)):
                entries[index] = OdtEntry()

    # -- start / stop ----------------------------------------------------------------------
    def start_stop(self, daq: int, mode: int) -> int:
        """START_STOP_DAQ_LIST: 0 stop, 1 start, 2 select; returns the list's first PID."""
        target = self._list(daq)
        if mode not in (0, 1, 2):
            raise XcpError(ErrorCode.ERR_MODE_NOT_VALID, f"START_STOP_DAQ_LIST mode {mode}")
        self._number_pids()
        if mode == 0:
            target.running = False
        else:
            self._check(daq, target)
            if mode == 1:
                self._start(target)
            else:
                target.selected = True
        return target.first_pid

    def start_stop_synch(self, mode: int) -> None:
        """START_STOP_SYNCH: 0 stop all, 1 start selected, 2 stop selected."""
        if mode not in (0, 1, 2):
            raise XcpError(ErrorCode.ERR_MODE_NOT_VALID, f"START_STOP_SYNCH mode {mode}")
        for target in self.lists:
            if mode == 0:
                target.running = False
            elif target.selected:
                if mode == 1:
                    self._start(target)
                else:
                    target.running = False
            target.selected = False   # a selection is used once

    @property
    def running(self) -> bool:
        return any(d.running for d in self.lists)

    def stop_all(self) -> None:
        for target in self.lists:
            target.running = target.selected = False

    # -- sampling --------------------------------------------------------------------------
    def sample(self, event: int, timestamp_us: int, read: Callable[[int, int, int], bytes]) -> list[bytes]:
        """The DTOs of every running list on ``event``, read now (one consistent sample)."""
        packets: list[bytes] = []
        stamp = _TIMESTAMP.pack(timestamp_us & 0xFFFFFFFF)
        for target in self.lists:
            if not target.running or target.event != event:
                continue
            target._countdown -= 1
            if target._countdown > 0:
                continue
            target._countdown = target.prescaler
            for index, entries in enumerate(target.odts):
                parts = [bytes([target.first_pid + index])]
                if index == 0 and target.timestamp:
                    parts.append(stamp)
                parts.extend(read(e.address, e.extension, e.size) for e in entries)
                packets.append(b"".join(parts))
        return packets

    # -- helpers ---------------------------------------------------------------------------
    def _start(self, target: DaqList) -> None:
        target.running = True
        target._countdown = 1

    def _number_pids(self) -> None:
        pid = 0
        for target in self.lists:
            target.first_pid = pid
            pid += len(target.odts)

    def _check(self, daq: int, target: DaqList) -> None:
        if not target.odts or not target.mode_set:
            raise XcpError(ErrorCode.ERR_DAQ_CONFIG, f"DAQ list {daq} has no ODTs or no mode")
        for index, entries in enumerate(target.odts):
            if any(e.size == 0 for e in entries):
                raise XcpError(ErrorCode.ERR_DAQ_CONFIG, f"ODT {index} of DAQ list {daq} has unwritten entries")
            size = 1 + sum(e.size for e in entries) + (TIMESTAMP_BYTES if index == 0 and target.timestamp else 0)
            if size > self.limits.max_dto:
                raise XcpError(ErrorCode.ERR_DAQ_CONFIG,
                               f"ODT {index} of DAQ list {daq} needs {size} bytes, MAX_DTO is {self.limits.max_dto}")

    def _list(self, daq: int) -> DaqList:
        if not 0 <= daq < len(self.lists):
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"DAQ list {daq}; {len(self.lists)} allocated")
        return self.lists[daq]

    def _odt(self, daq: int, odt: int) -> list[OdtEntry]:
        target = self._list(daq)
        if not 0 <= odt < len(target.odts):
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, f"ODT {odt}; DAQ list {daq} has {len(target.odts)}")
        return target.odts[odt]


__all__ = ["DaqLimits", "DaqList", "DaqTable", "MODE_RUNNING", "MODE_SELECTED", "MODE_TIMESTAMP", "OdtEntry",
           "TIMESTAMP_BYTES"]
