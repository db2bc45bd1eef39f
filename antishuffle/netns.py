"""The loopback-only network namespace: the one place this project opens ``udp_multicast``.

Nothing sent inside a private network namespace whose only interface is loopback leaves
the machine.

``NETNS_COMMAND`` runs a command in one (the shipped ``scripts/in-private-netns``: root or an
unprivileged user namespace); ``private_netns_problem()`` says why this machine cannot give
one, or None.  Every cross-process test and the bus benchmark ask it first.
"""

from __future__ import annotations

import shutil
import subprocess
import sys

from antishuffle.resources import script_file

NETNS_COMMAND: tuple[str, ...] = ("sh", str(script_file("in-private-netns")))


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
