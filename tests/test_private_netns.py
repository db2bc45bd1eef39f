"""scripts/in-private-netns gives a loopback-only namespace with the multicast route, for
root and for an unprivileged user alike (README: "root, or an unprivileged user namespace")."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "in-private-netns"
# what the command inside sees: its interfaces and the route udp_multicast needs
INSIDE = "ip -o link show | cut -d: -f2 | tr -d ' '; ip route show 224.0.0.0/4"


def _as_user(uid: int, argv: list[str]) -> list[str]:
    if os.getuid() == uid:
        return argv
    if os.getuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("switching to an unprivileged user needs root and setpriv (util-linux)")
    return ["setpriv", f"--reuid={uid}", f"--regid={uid}", "--clear-groups", *argv]


def _check_loopback_only(proc: subprocess.CompletedProcess) -> None:
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.split()
    assert lines[0] == "lo" and "224.0.0.0/4" in proc.stdout and "dev lo" in proc.stdout, proc.stdout
    assert [line for line in proc.stdout.splitlines() if line and not line.startswith("224.")] == ["lo"]


def test_root_gets_a_loopback_only_namespace():
    if os.getuid() != 0:
        pytest.skip("run as a normal user: see the next test")
    _check_loopback_only(subprocess.run([str(SCRIPT), "sh", "-c", INSIDE], capture_output=True, text=True,
                                        timeout=30))


def test_an_unprivileged_user_gets_one_too():
    nobody = 65534
    probe = subprocess.run(_as_user(nobody, ["unshare", "-rn", "true"]), capture_output=True, text=True)
    if probe.returncode != 0:
        # the script then says why in one line (tested below); the kernel's policy is not ours
        pytest.skip(f"this kernel allows no unprivileged user namespace: {probe.stderr.strip()}")
    _check_loopback_only(subprocess.run(_as_user(nobody, [str(SCRIPT), "sh", "-c", INSIDE]), capture_output=True,
                                        text=True, timeout=30))


def test_without_any_namespace_it_says_what_to_do(tmp_path):
    # a PATH whose `unshare` always fails: the script's own answer, one line with the fix
    fake = tmp_path / "unshare"
    fake.write_text("#!/bin/sh\necho 'unshare: unshare failed: Operation not permitted' >&2\nexit 1\n")
    fake.chmod(0o755)
    env = {**os.environ, "PATH": f"{tmp_path}:{os.environ['PATH']}"}
    proc = subprocess.run([str(SCRIPT), "true"], capture_output=True, text=True, env=env, timeout=30)
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and "run as root, or allow unprivileged user namespaces" in proc.stderr


def test_no_command_is_a_usage_error():
    proc = subprocess.run([str(SCRIPT)], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and proc.stderr.startswith("usage:")
