"""The three layers of pyproject.toml's import-linter contracts hold (``lint-imports``)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LINT_IMPORTS = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")


@pytest.mark.skipif(LINT_IMPORTS is None, reason="import-linter is not installed (pip install -e '.[test]')")
def test_the_import_contracts_are_kept():
    proc = subprocess.run([LINT_IMPORTS, "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    kept = [line for line in proc.stdout.splitlines() if line.endswith("KEPT") or " KEPT (" in line]
    assert len(kept) == 3, proc.stdout[-2000:]
    assert "0 broken" in proc.stdout


def test_imports_inside_functions_are_deliberate_and_say_why():
    """Imports sit at the top of a module.  The few lazy ones (a heavy part only some runs
    need) say why in a comment just above them."""
    import ast

    unexplained = []
    for root in ("antishuffle", "ecu", "plant_sim"):
        for path in (REPO / root).rglob("*.py"):
            lines = path.read_text().splitlines()
            for node in ast.walk(ast.parse("\n".join(lines))):
                if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    continue
                for inner in ast.walk(node):
                    if isinstance(inner, (ast.Import, ast.ImportFrom)):
                        above = inner.lineno - 2
                        while above >= 0 and lines[above].strip().startswith(("import ", "from ")):
                            above -= 1
                        if above < 0 or "#" not in lines[above]:
                            unexplained.append(f"{path.relative_to(REPO)}:{inner.lineno}")
    assert not unexplained, f"imports inside functions without a reason above them: {unexplained}"
