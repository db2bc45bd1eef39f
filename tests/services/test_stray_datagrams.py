"""Another program on the udp_multicast bus puts on it what no CAN frame can be (a DLC that
disagrees with the data, an 11-bit id above 0x7FF, 12 data bytes in a classic frame, a
datagram that is not msgpack): python-can raises on each when it receives it.  The ECU and
the plant drop and count them (antishuffle.bus.node.recv_frame) and run the closed loop as
if nothing had been sent: every period answered, the logs undamaged, nothing logged that
was not a frame.  On main before the fix, the first stray killed both with a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import pytest

from netns_probe import NETNS_COMMAND, private_netns_problem

_problem = private_netns_problem()
pytestmark = pytest.mark.skipif(_problem is not None, reason=f"no private network namespace: {_problem}")

DRIVER = Path(__file__).with_name("stray_datagram_driver.py")
CYCLES = 500                 # the paper scenario: 10 s of 20 ms periods


def test_stray_datagrams_neither_stop_nor_disturb_the_pair(tmp_path):
    proc = subprocess.run([*NETNS_COMMAND, sys.executable, str(DRIVER), str(tmp_path)], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads(proc.stdout.strip().splitlines()[-1])
    assert run["exit_code"] == 0, run["output_tail"]
    assert min(run["sent"].values()) > 0, run["sent"]
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert timing["ecu_exit_code"] == 0 and timing["plant_exit_code"] == 0
    assert timing["plant_cycles"] == CYCLES and timing["plant_answered"] == CYCLES
    assert timing["plant_unanswered"] == 0 and timing["plant_fallback_cycles"] == 0
    assert timing["ecu_cycles"] - timing["ecu_timer_cycles"] == CYCLES
    for side in ("plant", "ecu"):
        log = timing["logs"][side]
        assert "error" not in log and log["damage"] == [], f"{side}.blf: {log.get('error') or log['damage']}"
        assert log["error_frames"] == 0 and log["unknown_ids"] == []      # a stray is not logged as a frame
        for name, m in log["messages"].items():
            assert (m["counter_jumps"], m["crc_errors"], m["dlc_errors"]) == (0, 0, 0), f"{side}.blf {name}: {m}"
    ecu_stats = json.loads((tmp_path / "ecu-stats.json").read_text())
    assert ecu_stats["unreadable_frames"] > 0               # the ECU saw them, and said so
    with can.BLFReader(tmp_path / "ecu.blf") as frames:
        assert all(msg.arbitration_id <= 0x7FF and len(msg.data) == msg.dlc <= 8 for msg in frames)
