"""The ECU's XCP slave: its calibration parameters and telemetry signals behind the XCP
addresses of ``ecu/xcp_layout.py``, writes through the one calibration path.

    read    the calibration region returns the values the next cycle runs on
            (``CalibrationExchange.latest``); the measurement region the last cycle's signals
    write   DOWNLOAD bytes gather per value until the value is whole (a FLOAT64 over CAN comes
            as 6 + 2 bytes); every value a DOWNLOAD completes goes, as one request, into
            ``CalibrationExchange.submit`` - the same validation, staging and cycle-boundary
            hand-over as a Zenoh write, the same change log and results.  A refused request
            answers ERR_OUT_OF_RANGE (outside the limits, or a configuration the ECU would not
            load), ERR_WRITE_PROTECTED (measurements; writes disabled), ERR_ACCESS_DENIED (no
            parameter at that address); nothing of it is applied.
    DAQ     at the end of each 20 ms cycle (event channel 0) ``on_cycle`` stores the cycle's
            signals and sends the DTOs of the running DAQ lists; ``XcpTelemetrySink`` calls it
            with the fields the ECU publishes as telemetry, so DAQ and Zenoh see the same
            sample.

One ``XcpSlave`` per transport (UDP, CAN), each its own connection state, over one memory.
"""

from __future__ import annotations

import bisect
import contextlib
import struct
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from antishuffle import __version__
from antishuffle.bus import load_database, open_bus
from antishuffle.bus.dbc import xcp_frame_ids
from antishuffle.config.loader import ConfigError
from antishuffle.telemetry.schema import ECU_TELEMETRY
from antishuffle.telemetry.sink import SinkBase, TelemetrySink
from antishuffle.xcp.protocol import ErrorCode, Resource, XcpError
from antishuffle.xcp.seed_key import KeyFileError, load_secret
from antishuffle.xcp.slave import EventChannel, SlaveConfig, XcpSlave
from antishuffle.xcp.transport import (
    CAN_MAX_CTO,
    CAN_MAX_DTO,
    UDP_MAX_CTO,
    UDP_MAX_DTO,
    CanServer,
    TransportError,
    UdpServer,
)
from ecu.calibration.checks import CalibrationError
from ecu.calibration.exchange import CalibrationExchange
from ecu.xcp_layout import (
    ADDRESS_EXTENSION,
    CALIBRATION_BASE,
    MEASUREMENT_BASE,
    CalibrationCell,
    MeasurementCell,
    calibration_layout,
    measurement_layout,
)
from ecu.service_config import XcpSection

EVENTS = (EventChannel("20 ms cycle", 20),)
MAX_DAQ_LISTS = 16


def _clock_us() -> int:
    return time.monotonic_ns() // 1000


class MeasurementImage:
    """The last cycle's telemetry signals as bytes (written by the control task only), packed
    by one ``struct`` call per cycle (the control task pays microseconds for it)."""

    def __init__(self, cells: Sequence[MeasurementCell]) -> None:
        self.cells = tuple(sorted(cells, key=lambda c: c.address))
        fmt, position = "<", MEASUREMENT_BASE
        for cell in self.cells:
            fmt += "x" * (cell.address - position) + cell.format.lstrip("<")
            position = cell.address + cell.size
        self._struct = struct.Struct(fmt)
        self.data = bytearray(self._struct.size)
        self._fields = [(cell.field, cell.raw) for cell in self.cells]
        self.cycles = 0

    def update(self, t_s: float, fields: Mapping[str, Any]) -> None:
        header = {"t_s": t_s, "seq": self.cycles}
        get = fields.get
        self._struct.pack_into(self.data, 0, *[raw(header[name] if name in header else get(name))
                                               for name, raw in self._fields])
        self.cycles += 1

    def read(self, address: int, length: int) -> bytes:
        offset = address - MEASUREMENT_BASE
        if offset < 0 or offset + length > len(self.data):
            raise XcpError(ErrorCode.ERR_ACCESS_DENIED, f"no signal at 0x{address:08X}+{length}")
        return bytes(self.data[offset:offset + length])


@dataclass(slots=True)
class _PartialElement:
    data: bytearray
    covered: int          # bit i set: byte i written


class CalibrationMemory:
    """``antishuffle.xcp.slave.Memory`` of one XCP connection over the ECU's calibration and
    measurement regions."""

    def __init__(self, exchange: CalibrationExchange, image: MeasurementImage, *, writes_enabled: bool) -> None:
        self._exchange = exchange
        self._image = image
        self.writes_enabled = writes_enabled
        self.cells = calibration_layout(exchange.latest.parameters)
        self._starts = [c.address for c in self.cells]
        self._end = self.cells[-1].address + self.cells[-1].size
        self._pending: dict[int, _PartialElement] = {}      # element address -> bytes so far
        self._image_of: tuple[int, bytes] | None = None      # (id of the set, its bytes)

    # -- reading ---------------------------------------------------------------------------
    def _calibration_bytes(self) -> bytes:
        latest = self._exchange.latest
        if self._image_of is None or self._image_of[0] != id(latest):
            image = bytearray(self._end - CALIBRATION_BASE)
            for cell in self.cells:
                offset = cell.address - CALIBRATION_BASE
                image[offset:offset + cell.size] = cell.encode(latest.value(cell.key))
            self._image_of = (id(latest), bytes(image))
        return self._image_of[1]

    def read(self, address: int, extension: int, length: int) -> bytes:
        if extension == ADDRESS_EXTENSION:
            if CALIBRATION_BASE <= address and address + length <= self._end:
                offset = address - CALIBRATION_BASE
                return self._calibration_bytes()[offset:offset + length]
            if address >= MEASUREMENT_BASE:
                return self._image.read(address, length)
        raise XcpError(ErrorCode.ERR_ACCESS_DENIED, f"nothing at 0x{address:08X}:{extension}+{length}")

    # -- writing ---------------------------------------------------------------------------
    def reset(self) -> None:
        self._pending.clear()

    def _cell_at(self, address: int) -> CalibrationCell | None:
        index = bisect.bisect_right(self._starts, address) - 1
        if index < 0:
            return None
        cell = self.cells[index]
        return cell if address < cell.address + cell.size else None

    def write(self, address: int, extension: int, data: bytes, source: str) -> None:
        if extension == ADDRESS_EXTENSION and address >= MEASUREMENT_BASE:
            raise XcpError(ErrorCode.ERR_WRITE_PROTECTED, "measurements are read-only")
        if extension != ADDRESS_EXTENSION or not CALIBRATION_BASE <= address < self._end:
            raise XcpError(ErrorCode.ERR_ACCESS_DENIED, f"no parameter at 0x{address:08X}:{extension}")
        if not self.writes_enabled:
            raise XcpError(ErrorCode.ERR_WRITE_PROTECTED, "calibration writes are disabled ([xcp] writes = false)")
        touched: dict[int, CalibrationCell] = {}       # element address -> its cell, in order
        for index in range(len(data)):
            cell = self._cell_at(address + index)
            if cell is None:
                raise XcpError(ErrorCode.ERR_ACCESS_DENIED, f"no parameter at 0x{address + index:08X}")
            size = cell.element_size
            touched.setdefault(cell.address + (address + index - cell.address) // size * size, cell)
        # gather the bytes; values whole now go to the calibration path as one request
        complete: dict[str, tuple[CalibrationCell, dict[int, bytes]]] = {}
        for element, cell in touched.items():
            size = cell.element_size
            partial = self._pending.get(element) or _PartialElement(bytearray(size), 0)
            for offset in range(size):
                position = element + offset - address
                if 0 <= position < len(data):
                    partial.data[offset] = data[position]
                    partial.covered |= 1 << offset
            if partial.covered == (1 << size) - 1:
                self._pending.pop(element, None)
                complete.setdefault(cell.key, (cell, {}))[1][element] = bytes(partial.data)
            else:
                self._pending[element] = partial
        if not complete:
            return
        latest = self._exchange.latest
        changes: dict[str, Any] = {}
        for key, (cell, elements) in complete.items():
            old = latest.value(key)
            values = cell.elements(old)
            for element, raw in elements.items():
                values[(element - cell.address) // cell.element_size] = cell.unpack(raw)[0]
            changes[key] = cell.decode(values, old)
        try:
            # writer: what authenticated the master (XCP's seed & key unlocked CAL/PAG)
            self._exchange.submit(changes, source=source or "xcp", request_id=f"xcp-{uuid.uuid4().hex[:12]}",
                                  writer="xcp seed & key")
        except CalibrationError as exc:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, str(exc)) from None


class EcuXcp:
    """The ECU's XCP slaves and their transports; ``on_cycle`` at the end of every cycle."""

    def __init__(self, exchange: CalibrationExchange, *, writes_enabled: bool, secret: bytes,
                 identification: str, a2l_name: str) -> None:
        regimes = [r.name for r in exchange.latest.settings.regimes]
        self.image = MeasurementImage(measurement_layout(regimes))
        self._exchange = exchange
        self._writes_enabled = writes_enabled
        self._secret = secret
        self._identification = identification
        self._a2l_name = a2l_name
        self.servers: list[Any] = []
        self.memories: list[CalibrationMemory] = []
        self.endpoints: list[str] = []

    @property
    def banner(self) -> str:
        where = ", ".join(self.endpoints) or "no transport"
        if self._writes_enabled:
            return f"XCP CALIBRATION WRITES ENABLED on {where} (seed & key for CAL/PAG and DAQ)"
        return f"XCP read-only on {where} (seed & key for DAQ; DOWNLOAD refused)"

    def new_slave(self, max_cto: int, max_dto: int) -> XcpSlave:
        """A slave (one connection state) over the ECU's memory, for one transport."""
        memory = CalibrationMemory(self._exchange, self.image, writes_enabled=self._writes_enabled)
        self.memories.append(memory)
        config = SlaveConfig(max_cto=max_cto, max_dto=max_dto, events=EVENTS,
                             identification=self._identification, a2l_name=self._a2l_name,
                             protected=Resource.CAL_PAG | Resource.DAQ, secret=self._secret,
                             max_daq_lists=MAX_DAQ_LISTS)
        return XcpSlave(config, memory, clock_us=_clock_us)

    def add_server(self, server: Any) -> None:
        """A started transport server (``UdpServer``, ``CanServer``) whose slave came from
        ``new_slave``; closed by ``close``."""
        self.servers.append(server)

    def on_cycle(self, t_s: float, fields: Mapping[str, Any]) -> None:
        """The cycle's signals into the measurement image, then one DAQ event (channel 0)."""
        self.image.update(t_s, fields)
        stamp = _clock_us()
        for server in self.servers:
            packets = server.slave.sample(0, stamp)
            if packets:
                server.send_dtos(packets)

    @property
    def refused_writes(self) -> int:
        return sum(server.slave.refused_writes for server in self.servers)

    def close(self) -> None:
        for server in reversed(self.servers):
            server.close()
        self.servers.clear()


def enter_xcp(stack: contextlib.ExitStack, section: XcpSection, config_path: Path, exchange: CalibrationExchange,
              bus_cfg: Mapping[str, Any]) -> EcuXcp | None:
    """The XCP slave of ``[xcp]`` (``None`` when not enabled) on its transports, closed with
    ``stack``: XCP on UDP on ``[xcp.udp]``, XCP on CAN on its own handle of the ECU's bus
    (``bus_cfg``) with the DBC's XCP frame ids.  A missing key file, a port in use or a bus
    that will not open is a ``ConfigError`` naming the key."""
    if not section.enabled:
        return None
    try:
        secret = load_secret(section.key_path(config_path.parent))
    except KeyFileError as exc:
        raise ConfigError(config_path, "xcp.key_file", str(exc)) from None
    xcp = EcuXcp(exchange, writes_enabled=section.writes, secret=secret,
                 identification=f"antishuffle ECU {__version__}", a2l_name="ecu")
    stack.callback(xcp.close)
    if section.udp.enabled:
        try:
            server = UdpServer(xcp.new_slave(UDP_MAX_CTO, UDP_MAX_DTO), section.udp.host, section.udp.port)
        except TransportError as exc:
            raise ConfigError(config_path, "xcp.udp", str(exc)) from None
        server.start()
        xcp.add_server(server)
        xcp.endpoints.append(f"udp {server.address[0]}:{server.address[1]}")
    if section.can.enabled:
        command_id, response_id = xcp_frame_ids(load_database())
        try:
            bus = open_bus(dict(bus_cfg))
        except Exception as exc:  # noqa: BLE001 - python-can raises many kinds for a bus that will not open
            raise ConfigError(config_path, "xcp.can", f"XCP on CAN cannot open its bus {dict(bus_cfg)}: {exc}") from None
        server = CanServer(xcp.new_slave(CAN_MAX_CTO, CAN_MAX_DTO), bus, command_id=command_id,
                           response_id=response_id, channel_label=f"{bus_cfg.get('interface')}:{bus_cfg.get('channel')}")
        server.start()
        xcp.add_server(server)
        xcp.endpoints.append(f"can 0x{command_id:03X}/0x{response_id:03X}")
    return xcp


class XcpTelemetrySink(SinkBase):
    """A telemetry sink that hands every ECU cycle's fields to ``EcuXcp.on_cycle`` and then
    publishes everything to ``inner`` (the Zenoh publisher or the null one): the XCP DAQ
    event of the cycle.  Closing it leaves ``inner`` and the slave to their owners."""

    def __init__(self, inner: TelemetrySink, xcp: EcuXcp) -> None:
        self._inner = inner
        self._xcp = xcp

    def publish(self, stream: str, t_s: float, fields: Mapping[str, Any]) -> bool:
        if stream == ECU_TELEMETRY.name:
            self._xcp.on_cycle(t_s, fields)
        return self._inner.publish(stream, t_s, fields)


__all__ = ["CalibrationMemory", "EVENTS", "EcuXcp", "MAX_DAQ_LISTS", "MeasurementImage", "XcpTelemetrySink",
           "enter_xcp"]
