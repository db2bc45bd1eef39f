"""open_bus: configuration checks, the loopback-only rule for udp_multicast, and real
round trips on the virtual bus (in-process) and udp_multicast (in a private netns)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import pytest

from antishuffle.bus import interfaces
from antishuffle.bus.codec import FrameStatus
from antishuffle.bus.interfaces import (
    BusConfigError,
    NamespaceError,
    bus_kwargs,
    exact_id_filters,
    open_bus,
    require_loopback_only_namespace,
)
from antishuffle.bus.monitor import ReceiveMonitor


def _unique_channel() -> str:
    return f"test-{uuid.uuid4().hex}"


# --------------------------------------------------------------- configuration


def test_udp_multicast_defaults_to_the_ipv4_group_and_classic_can():
    assert bus_kwargs({"interface": "udp_multicast"}) == {
        "interface": "udp_multicast", "channel": "239.74.163.2", "port": 43113, "fd": False}
    assert bus_kwargs({"interface": "udp_multicast", "port": 50000})["port"] == 50000


def test_a_can_ini_section_passes_through_with_python_can_conversions():
    section = {"bustype": "socketcan", "channel": "vcan0", "bitrate": "500000",
               "receive_own_messages": "True", "fd": "False"}
    assert bus_kwargs(section) == {"interface": "socketcan", "channel": "vcan0",
                                   "bitrate": 500000, "receive_own_messages": True,
                                   "fd": False}


def test_virtual_options_and_filters_pass_through():
    filters = exact_id_filters([0x110, 0x111])
    kwargs = bus_kwargs({"interface": "virtual", "channel": "c", "receive_own_messages": True,
                         "can_filters": filters, "rx_queue_size": 10})
    assert kwargs == {"interface": "virtual", "channel": "c", "receive_own_messages": True,
                      "can_filters": filters, "rx_queue_size": 10}
    assert filters[0] == {"can_id": 0x110, "can_mask": 0x7FF, "extended": False}


@pytest.mark.parametrize(("cfg", "match"), [
    ({"interface": "pcan", "channel": "PCAN_USBBUS1"}, "interface must be one of"),
    ({"channel": "vcan0"}, "interface must be one of"),
    ({"interface": "socketcan"}, "needs a channel"),
    ({"interface": "virtual", "fd": True}, "classic CAN"),
    ({"interface": "socketcan", "channel": "vcan0", "fd": "true"}, "classic CAN"),
    ({"interface": "virtual", "receive_own_messages": "maybe"}, "true or false"),
    ({"interface": "udp_multicast", "channel": "ff15::1"}, "'ff15::1' is an IPv6 address; in-private-netns routes "
                                                          "IPv4 groups only: use an IPv4 multicast group"),
    ({"interface": "udp_multicast", "channel": "127.0.0.1"}, "'127.0.0.1' is a unicast address, not a multicast group"),
    ({"interface": "udp_multicast", "channel": "10.0.0.1"}, "'10.0.0.1' is a unicast address, not a multicast group"),
    ({"interface": "udp_multicast", "channel": "vcan0"}, "'vcan0' is not an IP address: use an IPv4 multicast group "
                                                        r"\(224.0.0.0/4\), e.g. 239.74.163.2"),
    ({"interface": "udp_multicast", "channel": "239.1.1.1:99"}, r"has a port: give the group alone \(239.1.1.1\) "
                                                               r"and the port apart \(port = 99 in \[bus\]"),
    ({"interface": "udp_multicast", "channel": "10.0.0.1:99"}, "'10.0.0.1:99' is not an IP address"),
    ({"interface": "udp_multicast", "receive_own_messages": True}, "own frames"),
])
def test_bad_configurations_are_refused(cfg, match):
    with pytest.raises(BusConfigError, match=match):
        bus_kwargs(cfg)


# --------------------------------------------------------------- namespace rule


def test_udp_multicast_is_refused_beside_a_real_interface(monkeypatch):
    monkeypatch.setattr(interfaces.socket, "if_nameindex", lambda: [(1, "lo"), (2, "eth0")])

    def must_not_open(*args, **kwargs):
        raise AssertionError("can.Bus must not be reached")

    monkeypatch.setattr(interfaces.can, "Bus", must_not_open)
    with pytest.raises(NamespaceError, match=r"\['eth0'\]"):
        require_loopback_only_namespace()
    with pytest.raises(NamespaceError, match="unshare -n"):
        open_bus({"interface": "udp_multicast"})


def test_a_loopback_only_namespace_is_accepted(monkeypatch):
    monkeypatch.setattr(interfaces.socket, "if_nameindex", lambda: [(1, "lo")])
    require_loopback_only_namespace()


def test_open_bus_never_reads_python_can_configuration(monkeypatch):
    calls = []
    monkeypatch.setattr(interfaces.can, "Bus", lambda **kwargs: calls.append(kwargs))
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_BITRATE", "125000")
    open_bus({"interface": "virtual", "channel": "x"})
    assert calls == [{"ignore_config": True, "interface": "virtual", "channel": "x"}]


# --------------------------------------------------------------- round trips


def test_virtual_bus_round_trip(codec, database, nominal_values):
    channel = _unique_channel()
    with open_bus({"interface": "virtual", "channel": channel}) as sender, \
            open_bus({"interface": "virtual", "channel": channel,
                      "can_filters": exact_id_filters([0x110, 0x111])}) as receiver:
        monitor = ReceiveMonitor(database, ["ESC_WheelSpeedRear", "ESC_WheelSpeedFront"])
        sender.send(codec.encode("ASC_Status", nominal_values["ASC_Status"]).to_can_message())
        for name in ("ESC_WheelSpeedRear", "ESC_WheelSpeedFront"):
            sender.send(codec.encode(name, nominal_values[name]).to_can_message())
        received = [receiver.recv(timeout=1.0) for _ in range(2)]
        assert receiver.recv(timeout=0.05) is None  # ASC_Status was filtered out
        for t_ns, message in enumerate(received):
            result = monitor.update(message.arbitration_id, message.data, t_ns,
                                    dlc=message.dlc, is_extended_id=message.is_extended_id)
            assert result.status is FrameStatus.OK
        assert monitor.all_valid
        assert dict(monitor.values("ESC_WheelSpeedFront")) == pytest.approx(
            nominal_values["ESC_WheelSpeedFront"])


def test_virtual_bus_receive_own_messages(codec, nominal_values):
    with open_bus({"interface": "virtual", "channel": _unique_channel(),
                   "receive_own_messages": True}) as bus:
        frame = codec.encode("ASC_TorqueComp", nominal_values["ASC_TorqueComp"])
        bus.send(frame.to_can_message())
        echoed = bus.recv(timeout=1.0)
        assert echoed is not None and bytes(echoed.data) == frame.data


_UDP_ROUND_TRIP = textwrap.dedent("""
    import subprocess
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    subprocess.run(["ip", "route", "add", "224.0.0.0/4", "dev", "lo"], check=True)
    from antishuffle.bus import load_database, MessageCodec, ReceiveMonitor, open_bus
    database = load_database()
    codec = MessageCodec(database)
    monitor = ReceiveMonitor(database, ["ESC_WheelSpeedFront"])
    cfg = {"interface": "udp_multicast", "port": 43999}
    with open_bus(cfg) as sender, open_bus(cfg) as receiver:
        frame = codec.encode("ESC_WheelSpeedFront", {"WheelSpeedFL": 1.5, "WheelSpeedFR": 2.5})
        sender.send(frame.to_can_message())
        message = receiver.recv(timeout=2.0)
        assert not message.is_fd
        result = monitor.update(message.arbitration_id, message.data, 0, dlc=message.dlc)
        print(result.status.name, dict(result.signals))
""")


def test_udp_multicast_round_trip_in_a_private_network_namespace():
    unshare, ip = shutil.which("unshare"), shutil.which("ip")
    if unshare is None or ip is None:
        pytest.skip("needs unshare and ip")
    probe = subprocess.run([unshare, "-n", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot create a network namespace: {probe.stderr.decode().strip()}")
    repository = Path(__file__).resolve().parents[2]
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(repository), os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run([unshare, "-n", sys.executable, "-c", _UDP_ROUND_TRIP],
                            capture_output=True, text=True, timeout=60, cwd=repository, env=env)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("OK {'WheelSpeedFL': 1.5, 'WheelSpeedFR': 2.5}")


def test_only_a_logger_asks_for_can_fd_frames():
    """The nodes open classic CAN; ``receive_fd`` (record, timing) receives FD frames too."""
    for cfg in ({"interface": "socketcan", "channel": "vcan0"}, {"interface": "udp_multicast"}):
        assert bus_kwargs(cfg)["fd"] is False
        assert bus_kwargs(cfg, receive_fd=True)["fd"] is True
    with pytest.raises(BusConfigError, match="fd must be false"):
        bus_kwargs({"interface": "udp_multicast", "fd": True})
