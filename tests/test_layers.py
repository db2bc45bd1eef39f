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
