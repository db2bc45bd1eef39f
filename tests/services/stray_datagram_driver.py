"""Run inside a private network namespace: ECU and plant as two processes on udp_multicast
(``antishuffle.apps.crossprocess``, lockstep) while a third program puts on the bus what no
CAN frame can be, every few milliseconds from the ECU's first answer until the pair is done:

    dlc         a frame whose DLC disagrees with its data (python-can, check=False)
    id          an 11-bit frame with the id 0x911
    long        a classic frame with 12 data bytes
    garbage     a datagram that is not msgpack at all

Prints one JSON line: the pair's exit code and the strays sent of each kind.

    python stray_datagram_driver.py OUT_DIR
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import can

from antishuffle.bus import open_bus
from antishuffle.bus.interfaces import UDP_MULTICAST_DEFAULT_GROUP, UDP_MULTICAST_DEFAULT_PORT
from antishuffle.bus.node import recv_frame

STRAY_EVERY_S = 0.005
TORQUE_COMP_ID = 0x120      # ASC_TorqueComp, the ECU's answer


def _udp_receive_buffer_drops() -> int | None:
    """Datagrams this namespace's sockets dropped because their receive buffer was full."""
    try:
        lines = [line.split() for line in open("/proc/net/snmp") if line.startswith("Udp:")]
        return int(lines[1][lines[0].index("RcvbufErrors")])
    except (OSError, ValueError, IndexError):
        return None


def main(out_dir: str) -> int:
    pair = subprocess.Popen([sys.executable, "-m", "antishuffle.apps.crossprocess", "--out", out_dir,
                             "--pacing", "lockstep"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    strays = {
        "dlc": can.Message(arbitration_id=0x111, data=bytes(8), dlc=3, is_extended_id=False, check=False),
        "id": can.Message(arbitration_id=0x911, data=bytes(8), is_extended_id=False, check=False),
        "long": can.Message(arbitration_id=0x100, data=bytes(12), is_extended_id=False, check=False),
    }
    sent = dict.fromkeys([*strays, "garbage"], 0)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
    with open_bus({"interface": "udp_multicast"}) as bus:
        # From the ECU's first answer on: a node that is still starting up reads nothing, and
        # strays filling its socket's receive buffer then would drop the first frames it is
        # sent (transport loss, not what is tested here).
        answering = False
        while pair.poll() is None:
            while (msg := recv_frame(bus, timeout=0.0)) is not None:   # read this socket too
                answering = answering or msg.arbitration_id == TORQUE_COMP_ID
            if answering:
                for kind, stray in strays.items():
                    bus.send(stray)
                    sent[kind] += 1
                raw.sendto(b"\xc1 not a frame", (UDP_MULTICAST_DEFAULT_GROUP, UDP_MULTICAST_DEFAULT_PORT))
                sent["garbage"] += 1
            time.sleep(STRAY_EVERY_S)
    raw.close()
    output = pair.stdout.read()
    print(json.dumps({"exit_code": pair.returncode, "sent": sent, "udp_receive_buffer_drops": _udp_receive_buffer_drops(),
                      "output_tail": output[-3000:]}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
