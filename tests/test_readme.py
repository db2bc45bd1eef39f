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


def _update_readme_module():
    import importlib.machinery
    import importlib.util

    loader = importlib.machinery.SourceFileLoader("update_readme", str(REPO / "scripts" / "update-readme"))
    spec = importlib.util.spec_from_loader("update_readme", loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


def test_the_code_layout_table_lists_every_module_and_goes_stale_with_the_tree():
    update = _update_readme_module()
    table = update.code_layout()
    for root in ("antishuffle", "ecu", "plant_sim"):
        for path in (REPO / root).rglob("*.py"):
            rel = path.relative_to(REPO)
            parent = rel.parent.as_posix()
            if path.name == "__init__.py":
                continue
            if parent in ("antishuffle", "antishuffle/apps", "ecu", "plant_sim"):
                assert f"`{rel.as_posix()}`" in table, rel          # a row of its own
            else:                                                     # named in its sub-package's row
                assert re.search(rf"`{parent}/` \([^)]*\b{path.stem}\b", table), rel
    text = (REPO / "README.md").read_text()
    stale = text.replace(table.splitlines()[3] + "\n", "")   # one module's row lost
    assert stale != text and update.render(stale) == text
