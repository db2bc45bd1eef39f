"""The loopback-only network namespace: the one place this project opens ``udp_multicast``.

Nothing sent inside a private network namespace whose only interface is loopback leaves
the machine.

``NETNS_COMMAND`` runs a command in one (the shipped ``scripts/in-private-netns``: root or an
unprivileged user namespace); ``private_netns_problem()`` says why this machine cannot give
one, or None.  Every cross-process test and the bus benchmark ask it first.
``udp_multicast_group_problem(channel)`` says why a ``udp_multicast`` channel is no group
the namespace delivers (pure: the bus config and the service configs check it).
"""

from __future__ import annotations

import ipaddress
import shutil
import subprocess
import sys

from antishuffle.resources import script_file

NETNS_COMMAND: tuple[str, ...] = ("sh", str(script_file("in-private-netns")))
UDP_MULTICAST_DEFAULT_GROUP = "239.74.163.2"


def udp_multicast_group_problem(channel: str) -> str | None:
    """Why ``channel`` is not a ``udp_multicast`` group: an IPv4 multicast address, the
    groups in-private-netns routes over lo (224.0.0.0/4); None when it is one."""
    use = f"use an IPv4 multicast group (224.0.0.0/4), e.g. {UDP_MULTICAST_DEFAULT_GROUP}"
    try:
        address = ipaddress.ip_address(channel)
    except ValueError:
        host, colon, port = channel.rpartition(":")
        if colon and port.isdigit() and udp_multicast_group_problem(host) is None:
            return (f"{channel!r} has a port: give the group alone ({host}) and the port apart "
                    f"(port = {port} in [bus]; antishuffle record: --port {port})")
        return f"{channel!r} is not an IP address: {use}"
    if address.version == 6:
        return f"{channel!r} is an IPv6 address; in-private-netns routes IPv4 groups only: {use}"
    if not address.is_multicast:
        return f"{channel!r} is a unicast address, not a multicast group: {use}"
    return None


def private_netns_problem(timeout_s: float = 60.0) -> str | None:
    """None when ``NETNS_COMMAND`` gives a namespace with ``lo`` only, else why not."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip (iproute2) not installed"
    try:
        probe = subprocess.run([*NETNS_COMMAND, sys.executable, "-c",
                                "import socket; print([n for _, n in socket.if_nameindex()])"],
                               capture_output=True, text=True, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot run in-private-netns: {exc}"
    if probe.returncode != 0:
        return f"cannot create a private network namespace: {probe.stderr.strip()[-200:]}"
    if probe.stdout.strip() != "['lo']":
        return f"the namespace has other interfaces: {probe.stdout.strip()}"
    return None
