"""Can this machine give a test a private network namespace whose only interface is
loopback (``scripts/in-private-netns``)?  The one probe every cross-process test uses."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

NETNS = Path(__file__).resolve().parents[1] / "scripts" / "in-private-netns"


def private_netns_problem() -> str | None:
    """None when ``scripts/in-private-netns`` gives a loopback-only namespace here, else why not."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip (iproute2) not installed"
    probe = subprocess.run([str(NETNS), sys.executable, "-c",
                            "import socket; print([n for _, n in socket.if_nameindex()])"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        return f"cannot create a private network namespace: {probe.stderr.strip()[-200:]}"
    if probe.stdout.strip() != "['lo']":
        return f"the namespace has other interfaces: {probe.stdout.strip()}"
    return None
