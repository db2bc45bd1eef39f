"""Run inside ``scripts/in-private-netns``: start recording processes on udp_multicast, feed
them frames, stop them with a signal, and report as JSON on stdout.

Input (stdin): a JSON list of cases, each
    {"name", "cmd": [argv], "ready": "word on stdout", "group": "239.x.y.z", "port": P,
     "signal": "SIGINT" | "SIGTERM", "feed": "golden" | N}
(a socket bound to a port receives every group joined on that port: one port per case)
"golden" feeds the golden log's input frames (what the ECU answers, 20 then 5 ms per cycle);
N feeds N frames of an id no process sends; "fd:N" the same, every second one a CAN FD frame
of 64 bytes with bit-rate switch. All cases run at once, each on its own group.
Output: {name: {"rc", "frames_fed", "ecu_frames_seen", "stdout", "stderr"}}.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from logs_helpers import GOLDEN_LOG, child_env  # noqa: E402

from antishuffle.bus import open_bus  # noqa: E402

INPUT_IDS = {0x100, 0x110, 0x111}
ECU_IDS = {0x120, 0x300}


def _drain(stream, lines: list[str], word: str | None, found: threading.Event) -> threading.Thread:
    """Read ``stream`` to its end in a thread; set ``found`` when a line holds ``word``."""
    def reader() -> None:
        for line in stream:
            lines.append(line)
            if word is not None and word in line:
                found.set()
        found.set()

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    return thread


def _unknown_id_frames(feed: str) -> list[can.Message]:
    """N frames of id 0x7A1, the first data byte counting; with "fd:N" every second one is CAN FD."""
    fd = feed.startswith("fd:")
    count = int(feed.removeprefix("fd:"))
    return [can.Message(arbitration_id=0x7A1, is_extended_id=False, is_fd=fd and k % 2 == 1,
                        bitrate_switch=fd and k % 2 == 1,
                        data=bytes([k % 256, 1]) + (bytes(62) if fd and k % 2 == 1 else b""))
            for k in range(count)]


def main() -> int:
    cases = json.load(sys.stdin)
    golden = [m for m in can.LogReader(str(GOLDEN_LOG)) if m.arbitration_id in INPUT_IDS]
    procs, out, err, ready, readers, buses = {}, {}, {}, {}, {}, {}
    try:
        for case in cases:
            name = case["name"]
            buses[name] = open_bus({"interface": "udp_multicast", "channel": case["group"], "port": case["port"]},
                                   receive_fd=str(case["feed"]).startswith("fd:"))
            out[name], err[name], ready[name] = [], [], threading.Event()
            procs[name] = subprocess.Popen(case["cmd"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                           text=True, env=child_env(), cwd=HERE.parents[1])
            readers[name] = (_drain(procs[name].stdout, out[name], case["ready"], ready[name]),
                             _drain(procs[name].stderr, err[name], None, threading.Event()))
        for case in cases:
            name = case["name"]
            if not (ready[name].wait(60.0) and any(case["ready"] in line for line in out[name])):
                raise RuntimeError(f"{name}: no '{case['ready']}' line: {''.join(out[name])}{''.join(err[name])}")
        fed = {case["name"]: 0 for case in cases}
        seen = {case["name"]: 0 for case in cases}
        plans = {case["name"]: (golden if case["feed"] == "golden" else _unknown_id_frames(str(case["feed"])))
                 for case in cases}
        longest = max(len(p) for p in plans.values())
        for k in range(longest):
            for name, plan in plans.items():
                if k < len(plan):
                    msg = plan[k]
                    buses[name].send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                                 is_extended_id=False, is_fd=msg.is_fd,
                                                 bitrate_switch=msg.bitrate_switch))
                    fed[name] += 1
            if k % 3 == 2:
                # 20 ms per cycle for the first 25 cycles (an ECU's first steps are slow:
                # lazy imports, caches), then 5 ms; a receive queue that overflows drops
                time.sleep(0.020 if k < 75 else 0.005)
        deadline = time.monotonic() + 1.0                   # let the last answers arrive
        while time.monotonic() < deadline:
            for name, bus in buses.items():
                msg = bus.recv(timeout=0.01)
                if msg is not None and msg.arbitration_id in ECU_IDS:
                    seen[name] += 1
        for case in cases:
            procs[case["name"]].send_signal(getattr(signal, case["signal"]))
        report = {}
        for case in cases:
            name = case["name"]
            proc = procs[name]
            try:
                proc.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            for thread in readers[name]:
                thread.join(5.0)
            report[name] = {"rc": proc.returncode, "frames_fed": fed[name], "ecu_frames_seen": seen[name],
                            "stdout": "".join(out[name]), "stderr": "".join(err[name])}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
        for bus in buses.values():
            bus.shutdown()
    json.dump(report, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
