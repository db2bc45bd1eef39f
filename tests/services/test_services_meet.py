"""`antishuffle ecu` and `antishuffle plant` as two OS processes: with their defaults they
either talk (SocketCAN vcan0 where it exists) or refuse at once with one line saying what
to use; the in-process `virtual` bus, which would never reach the other process, is never
their default."""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time

import pytest

from antishuffle.resources import config_file
from antishuffle.service_support import has_network_interface, service_config_path
from netns_probe import NETNS_COMMAND, private_netns_problem

SERVICES = {"ecu": [sys.executable, "-m", "antishuffle.apps.cli", "ecu"],
            "plant": [sys.executable, "-m", "antishuffle.apps.cli", "plant"]}


@pytest.mark.skipif(has_network_interface("vcan0"), reason="vcan0 exists here: the defaults take SocketCAN")
def test_with_their_defaults_both_refuse_at_once_with_a_one_line_hint(tmp_path):
    start = time.monotonic()
    procs = {name: subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name, cmd in SERVICES.items()}
    outputs = {name: proc.communicate(timeout=120) for name, proc in procs.items()}
    elapsed_s = time.monotonic() - start
    for name, (out, err) in outputs.items():
        assert procs[name].returncode == 2, (name, out, err)
        lines = err.splitlines()
        assert len(lines) == 1, (name, err)
        assert lines[0].startswith(f"bus error: {name}: no --config, and this machine has no vcan0"), lines
        for hint in ("--interface socketcan", "scripts/in-private-netns", "--interface udp_multicast",
                     "antishuffle demo"):
            assert hint in lines[0], (hint, lines[0])
        assert "ready" not in out and "cycles" not in out, out       # no bus was opened, no run started
    # at once: neither waited for a peer (the plant's lockstep default waits 30 s for a first answer)
    assert elapsed_s < 30.0, f"the refusals took {elapsed_s:.1f} s"


def test_where_vcan0_exists_the_defaults_are_the_socketcan_configs(monkeypatch):
    monkeypatch.setattr("antishuffle.service_support.has_network_interface", lambda name: name == "vcan0")
    no_choice = argparse.Namespace(config=None, interface=None)
    for service in ("ecu", "plant"):
        assert service_config_path(service, no_choice) == config_file("services", f"{service}-socketcan.toml")
        for interface, suffix in (("udp_multicast", "udp"), ("virtual", "virtual"), ("socketcan", "socketcan")):
            chosen = argparse.Namespace(config=None, interface=interface)
            assert service_config_path(service, chosen) == config_file("services", f"{service}-{suffix}.toml")


def test_a_bus_this_machine_cannot_open_is_one_line_not_a_traceback(tmp_path):
    """SocketCAN where the kernel has none (or vcan0 is missing), udp_multicast outside a
    loopback-only namespace: one line each, naming what to do."""
    cases = []
    if [name for _, name in socket.if_nameindex()] != ["lo"]:
        cases.append((["--interface", "udp_multicast"], "run the command inside scripts/in-private-netns"))
    if not has_network_interface("vcan0"):
        cases.append((["--interface", "socketcan"], "cannot open socketcan vcan0"))
    if not cases:
        pytest.skip("both buses open here")
    for argv, words in cases:
        proc = subprocess.run([*SERVICES["ecu"], *argv, "--no-telemetry"], cwd=tmp_path, capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("bus error: ") and words in proc.stderr, \
            proc.stderr


@pytest.mark.parametrize(("channel", "words"), [
    ("notanip", "'notanip' is not an IP address: use an IPv4 multicast group (224.0.0.0/4), e.g. 239.74.163.2"),
    ("10.0.0.1", "'10.0.0.1' is a unicast address, not a multicast group"),
    ("239.1.1.1:99", "'239.1.1.1:99' has a port: give the group alone (239.1.1.1)"),
])
@pytest.mark.parametrize("command", [["ecu", "--no-telemetry"], ["plant", "--no-telemetry"],
                                     ["record", "out.blf"], ["timing", "--duration", "1"]], ids=lambda c: c[0])
def test_a_channel_that_is_no_multicast_group_is_one_line(tmp_path, command, channel, words):
    """python-can's BusConfigError was a traceback (exit 1) in every command that opens a bus;
    the check runs before any socket is opened."""
    proc = subprocess.run([sys.executable, "-m", "antishuffle.apps.cli", *command, "--interface", "udp_multicast",
                           "--channel", channel], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("bus error: ") and words in proc.stderr, \
        proc.stderr
    # the services name the option at fault (record and timing hand it to open_bus as it is)
    assert proc.stderr.startswith("bus error: --channel ") == (command[0] in ("ecu", "plant")), proc.stderr


_SHORT_SCENARIO = """
name = "short"
duration_s = 2.0
initial_speed_m_s = 5.0
initial_torque_nm = 15.0
road_sequence = [{ road = "dry", from_s = 0.0 }]
[demand]
initial_nm = 15.0
events = [{ kind = "step", at_s = 0.3, to_nm = 90.0 }]
"""

# Both services with nothing but --interface, in one private namespace: the ECU first (its
# "ready" line), then the plant for a 2 s scenario in real time, then SIGTERM to the ECU.
_PAIR = """
set -e
{ecu} --interface udp_multicast --no-telemetry --stats-json ecu.json > ecu.out 2>&1 &
ECU=$!
until grep -q ready ecu.out; do kill -0 $ECU; sleep 0.1; done
{plant} --interface udp_multicast --no-telemetry --scenario short.toml --stats-json plant.json > plant.out 2>&1
kill -TERM $ECU
wait $ECU
"""


@pytest.mark.skipif(private_netns_problem() is not None, reason="no private network namespace")
def test_two_processes_started_with_only_an_interface_exchange_frames(tmp_path):
    (tmp_path / "short.toml").write_text(_SHORT_SCENARIO)
    script = _PAIR.format(ecu=" ".join(SERVICES["ecu"]), plant=" ".join(SERVICES["plant"]))
    proc = subprocess.run([*NETNS_COMMAND, "sh", "-c", script], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    logs = {name: (tmp_path / f"{name}.out").read_text() for name in ("ecu", "plant")
            if (tmp_path / f"{name}.out").exists()}
    assert proc.returncode == 0, (proc.stderr, logs)
    ecu = json.loads((tmp_path / "ecu.json").read_text())
    plant = json.loads((tmp_path / "plant.json").read_text())
    assert plant["cycles"] == 100, plant
    assert ecu["frames_received"] == plant["frames_sent"] == 300, (ecu, plant)   # every sensor frame arrived
    assert plant["answered"] + plant["answered_late"] >= 1 and plant["frames_received"] >= 1, plant
    assert "ecu: on python-can's in-process 'virtual' bus" not in logs["ecu"]
