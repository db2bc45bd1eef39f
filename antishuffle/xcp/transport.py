"""XCP transport layers of the slave: XCP on Ethernet (UDP) and XCP on CAN (python-can).

Each server owns one receive thread that hands every command packet to its ``XcpSlave`` and
sends the responses; ``send_dtos`` (called by the application at an event, from its own
thread) sends DAQ packets without waiting: a packet that cannot go out at once is dropped
and counted, never queued behind the control task.

    XCP on UDP:  every datagram is [LEN: u16][CTR: u16][XCP packet], Intel byte order; the
                 slave's CTR counts every packet it sends.  Binds a loopback address only.
    XCP on CAN:  one XCP packet per classic CAN frame, commands on the master's identifier,
                 responses, errors and DTOs on the slave's; the slave pads its frames to 8
                 bytes (MAX_DLC_REQUIRED) and accepts 1..8 from the master.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import struct
import threading
from collections.abc import Iterable

import can

from antishuffle.bus.node import recv_frame
from antishuffle.xcp.protocol import Command
from antishuffle.xcp.slave import XcpSlave

log = logging.getLogger(__name__)

UDP_HEADER = struct.Struct("<HH")
DEFAULT_UDP_PORT = 5555
CAN_MAX_DTO = 8
CAN_MAX_CTO = 8
UDP_MAX_CTO = 255
UDP_MAX_DTO = 1400          # one Ethernet frame, headers included
_POLL_S = 0.1


class TransportError(OSError):
    """The transport cannot start (address in use, not loopback, no bus); the message says why."""


class _Server:
    name = "xcp"

    def __init__(self, slave: XcpSlave) -> None:
        self.slave = slave
        self.dropped_dtos = 0
        self.sent_dtos = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=self.name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        """Stop the receive thread and release the socket or bus; idempotent."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._release()

    def __enter__(self) -> _Server:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                self._receive_once()
            except Exception:  # noqa: BLE001 - one bad packet must not end the server
                log.exception("%s: receive failed", self.name)

    def _receive_once(self) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        raise NotImplementedError


class UdpServer(_Server):
    """XCP on Ethernet over UDP, on ``host`` (a loopback address) and ``port``."""

    name = "xcp-udp"

    def __init__(self, slave: XcpSlave, host: str = "127.0.0.1", port: int = DEFAULT_UDP_PORT) -> None:
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise TransportError(f"XCP on UDP binds a loopback address only (127.0.0.1), not {host!r}")
        super().__init__(slave)
        self._sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise TransportError(f"XCP on UDP cannot bind {host}:{port}: {exc.strerror or exc}") from None
        self._sock.settimeout(_POLL_S)
        self.address = self._sock.getsockname()[:2]
        self._peer: tuple | None = None
        self._counter = 0
        self._send_lock = threading.Lock()

    def _receive_once(self) -> None:
        try:
            datagram, peer = self._sock.recvfrom(65535)
        except TimeoutError:
            return
        except OSError:
            if self._stop.is_set():
                return
            raise
        offset = 0
        while offset + UDP_HEADER.size <= len(datagram):
            length, _ = UDP_HEADER.unpack_from(datagram, offset)
            packet = datagram[offset + UDP_HEADER.size:offset + UDP_HEADER.size + length]
            offset += UDP_HEADER.size + length
            if len(packet) < length or not packet:
                return
            if packet[0] == Command.CONNECT:
                self._peer = peer          # a new CONNECT takes the session over
                self.slave.source = f"xcp/udp {peer[0]}:{peer[1]}"
            elif peer != self._peer:
                continue                   # one master at a time
            self._send(self.slave.handle(packet), peer)

    def _send(self, packets: Iterable[bytes], peer) -> int:
        dropped = 0
        with self._send_lock:
            for packet in packets:
                frame = UDP_HEADER.pack(len(packet), self._counter) + packet
                self._counter = (self._counter + 1) & 0xFFFF
                try:
                    self._sock.sendto(frame, peer)
                except OSError:
                    dropped += 1
        return dropped

    def send_dtos(self, packets: list[bytes]) -> None:
        if packets and self._peer is not None:
            dropped = self._send(packets, self._peer)
            self.dropped_dtos += dropped
            self.sent_dtos += len(packets) - dropped

    def _release(self) -> None:
        self._sock.close()


class CanServer(_Server):
    """XCP on CAN on ``bus`` (the server's own handle on the bus; it closes it when
    ``owns_bus``): commands on ``command_id``, everything else on ``response_id``."""

    name = "xcp-can"

    def __init__(self, slave: XcpSlave, bus: can.BusABC, *, command_id: int, response_id: int,
                 channel_label: str = "", owns_bus: bool = True) -> None:
        super().__init__(slave)
        self._bus = bus
        self._owns_bus = owns_bus
        self.command_id = command_id
        self.response_id = response_id
        self.slave.source = f"xcp/can {channel_label} 0x{command_id:03X}".replace("  ", " ")
        bus.set_filters([{"can_id": command_id, "can_mask": 0x7FF, "extended": False}])

    def _receive_once(self) -> None:
        msg = recv_frame(self._bus, timeout=_POLL_S)
        if (msg is None or msg.arbitration_id != self.command_id or msg.is_extended_id
                or msg.is_remote_frame or msg.is_error_frame):
            return
        self._send(self.slave.handle(bytes(msg.data)))

    def _send(self, packets: Iterable[bytes]) -> int:
        dropped = 0
        for packet in packets:
            frame = can.Message(arbitration_id=self.response_id, is_extended_id=False,
                                data=packet.ljust(8, b"\x00"))
            try:
                self._bus.send(frame, timeout=0.0)
            except can.CanError:
                dropped += 1
        return dropped

    def send_dtos(self, packets: list[bytes]) -> None:
        if packets:
            dropped = self._send(packets)
            self.dropped_dtos += dropped
            self.sent_dtos += len(packets) - dropped

    def _release(self) -> None:
        if self._owns_bus:
            self._bus.shutdown()


__all__ = ["CAN_MAX_CTO", "CAN_MAX_DTO", "CanServer", "DEFAULT_UDP_PORT", "TransportError", "UDP_MAX_CTO",
           "UDP_MAX_DTO", "UdpServer"]
