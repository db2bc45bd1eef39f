"""Container health check: the service's CAN channel is up and MESSAGE is on it.

    python /app/healthcheck.py --config /app/config/services/ecu-socketcan.toml ASC_TorqueComp

Healthy (exit 0) when a frame of MESSAGE (a name from the DBC) arrives on the SocketCAN
channel of the service config within --timeout seconds.  The ECU sends ASC_TorqueComp
every 20 ms, in its safe state too while no input arrives, so the check says that the ECU
process runs its task and transmits.  Unhealthy (exit 1, with the reason) when the channel
does not exist (docker/setup-vcan.sh not run on the host, or the container not on the
host's network), is down, or carries no such frame.
"""

from __future__ import annotations

import argparse
import errno
import socket
import struct
import sys
import time
import tomllib
from pathlib import Path

CAN_FRAME = struct.Struct("=IB3x8s")
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_SFF_MASK = 0x000007FF
CAN_EFF_MASK = 0x1FFFFFFF
IFF_UP = 0x1


def channel_of(config: Path) -> str:
    bus = tomllib.loads(config.read_text()).get("bus", {})
    if bus.get("interface") != "socketcan":
        raise SystemExit(f"unhealthy: {config} uses interface {bus.get('interface')!r}; "
                         "only socketcan channels can be checked")
    return bus["channel"]


def frame_id(message: str) -> tuple[int, bool]:
    from antishuffle.bus import load_database

    msg = load_database().get_message_by_name(message)
    return msg.frame_id, msg.is_extended_frame


def wait_for_frame(channel: str, can_id: int, extended: bool, timeout_s: float) -> float:
    """Seconds until the first data frame ``can_id`` arrived on ``channel``."""
    try:
        socket.if_nametoindex(channel)
    except OSError:
        raise SystemExit(f"unhealthy: no network interface {channel} here "
                         "(run docker/setup-vcan.sh on the host; the container needs network_mode: host)")
    flags = int(Path(f"/sys/class/net/{channel}/flags").read_text(), 16)
    if not flags & IFF_UP:
        raise SystemExit(f"unhealthy: {channel} is down (ip link set up {channel})")
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
        if extended:
            want, mask = can_id | CAN_EFF_FLAG, CAN_EFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG
        else:
            want, mask = can_id, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG
        sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, struct.pack("=II", want, mask))
        try:
            sock.bind((channel,))
        except OSError as exc:
            raise SystemExit(f"unhealthy: cannot bind a CAN socket to {channel}: {errno.errorcode.get(exc.errno)}")
        start = time.monotonic()
        deadline = start + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            sock.settimeout(remaining)
            try:
                data = sock.recv(CAN_FRAME.size)
            except TimeoutError:
                break
            if len(data) == CAN_FRAME.size:
                return time.monotonic() - start
    raise SystemExit(f"unhealthy: no frame 0x{can_id:X} on {channel} within {timeout_s:g} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, required=True, help="the service config (its [bus] channel)")
    parser.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for the frame")
    parser.add_argument("message", help="a DBC message the service sends every cycle")
    args = parser.parse_args(argv)
    channel = channel_of(args.config)
    can_id, extended = frame_id(args.message)
    waited = wait_for_frame(channel, can_id, extended, args.timeout)
    print(f"healthy: {args.message} (0x{can_id:X}) on {channel} after {waited * 1e3:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
