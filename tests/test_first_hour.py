"""The README's first hour, run as written: the set-up block at the top (but `make test`,
which is what runs this test) and then every `sh` block of "Your first hour", in order, in
one shell started in the checkout (in CI: a clean clone) with no virtual environment on
PATH, as a newcomer's shell would be.  Afterwards every file the section names exists, the
changed scenario is the one simulated, and the log of the two processes is a realtime log
(periods that vary, latencies above zero), so the timing example has something to show."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from netns_probe import private_netns_problem

REPO = Path(__file__).resolve().parents[1]
SECTION = "## Your first hour"
OUT = "demo-out"      # everything the path writes (git-ignored; `make clean` removes it)


def _sh_blocks(text: str) -> list[str]:
    return re.findall(r"^```sh\n(.*?)^```", text, re.M | re.S)


def _setup_commands(readme: str) -> list[str]:
    """The commands of the README's first code block, but `make test`."""
    lines = [line.split("#", 1)[0].strip() for line in _sh_blocks(readme)[0].splitlines()]
    assert "make test" in lines, lines
    return [line for line in lines if line and line != "make test"]


def _section(readme: str) -> str:
    start = readme.index(f"\n{SECTION}\n")
    end = readme.find("\n## ", start + 1)
    return readme[start:end if end >= 0 else None]


def _newcomer_env() -> dict[str, str]:
    """This process's environment without any virtual environment and without the make
    that runs the tests: what a fresh terminal has."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("VIRTUAL_ENV", "PYTHONHOME", "PYTHONPATH", "MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    venvs = {Path(sys.prefix).resolve(), (REPO / ".venv").resolve()}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if p and Path(p).resolve().parent not in venvs)
    return env


def test_the_section_is_a_short_path_of_commands():
    readme = (REPO / "README.md").read_text()
    assert _setup_commands(readme) == ["make demo"]
    blocks = _sh_blocks(_section(readme))
    assert blocks, f"no sh block under {SECTION!r}"
    script = "\n".join(blocks)
    assert ". .venv/bin/activate" in script           # how to reach the installed commands
    for step in ("antishuffle simulate", "scripts/in-private-netns", "antishuffle timing"):
        assert step in script, step
    # what the path writes stays inside the git-ignored output folder
    for path in re.findall(r"(?:--out|--plot|--json|--histogram|--save)\s+(\S+)", script):
        assert path.startswith(f"{OUT}/"), path
    assert f"/{OUT}/" in (REPO / ".gitignore").read_text()


@pytest.mark.slow
@pytest.mark.skipif(private_netns_problem() is not None, reason="no private network namespace (root or user namespaces)")
@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_the_first_hour_runs_as_written(tmp_path):
    readme = (REPO / "README.md").read_text()
    section = _section(readme)
    script = "\n".join(["set -e -o pipefail", *_setup_commands(readme), *_sh_blocks(section)])
    (tmp_path / "first-hour.sh").write_text(script)
    start = time.monotonic()
    proc = subprocess.run(["bash", str(tmp_path / "first-hour.sh")], cwd=REPO, env=_newcomer_env(),
                          stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=900)
    elapsed_s = time.monotonic() - start
    print(f"the README's first hour ran in {elapsed_s:.0f} s")
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-4000:]

    # every output the section names is there
    named = set(re.findall(rf"\b{OUT}/[\w./-]*\w", section))
    assert named, "the section names none of its outputs"
    missing = sorted(p for p in named if not (REPO / p).exists())
    assert not missing, missing

    # the edited scenario is the one simulated (its name is in the table's header)
    assert "scenario my-scenario:" in proc.stdout, proc.stdout[-4000:]

    # the log of the two processes is a realtime one: the periods vary and the ECU's answers
    # take time (a lockstep log has every period exactly one cycle and every latency 0)
    timing_json = re.search(r"antishuffle timing .*?--json\s+(\S+)", section, re.S).group(1)
    timing = json.loads((REPO / timing_json).read_text())
    wheel = timing["messages"]["ESC_WheelSpeedFront"]
    assert wheel["count"] >= 400 and wheel["std_ms"] > 0.0 and wheel["min_period_ms"] < wheel["max_period_ms"], wheel
    latency = timing["latency"]
    assert latency["answered"] >= 1 and latency["negative"] == 0 and latency["p50_ms"] > 0.0, latency
