"""The README's generated sections match the DBC and the telemetry schema, and its two
set-up commands are the ones the Makefile and CI run."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_generated_sections_are_current():
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "update-readme"), "--check"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_the_two_setup_commands():
    text = (REPO / "README.md").read_text()
    head = text[: text.index("\n## ", text.index("make test"))]
    commands = re.findall(r"^(make \w+)", head, re.M)
    assert commands == ["make demo", "make test"]
    assert "make test" in (REPO / ".ci" / "run").read_text()
