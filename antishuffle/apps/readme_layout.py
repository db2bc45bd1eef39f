"""The README's code-layout table, from the docstrings of the tree.

Every package and module of the three layers with the first sentence of its docstring, and
what each other top-level folder holds.

A generated block of ``readme_figures`` (``<!-- BEGIN code-layout -->``).
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# The three layers of pyproject.toml's import-linter contracts, top down: (layer, package,
# sub-packages left out because another row of the table covers them).
LAYERS = (
    ("application", "antishuffle/apps", ()),
    ("service", "ecu", ()),
    ("service", "plant_sim", ()),
    ("base", "antishuffle", ("apps",)),
)
# What is not Python: every other top-level directory of the repository must be named here.
DATA = {
    "dbc": "the bus contract: the DBC file both services encode and decode through",
    "config": "data, validated at load: vehicle, roads, ECU tuning (Table I), scenarios, service, Zenoh "
              "and calibration configs",
    "docs": "the paper's equations, the plant and scenario values, the metrics, platform notes; the figures",
    "docker": "the image and compose file for vcan0 (README \"Run on vcan0 in Docker\")",
    "scripts": "tools: the loopback-only network namespace, test certificates, the receive fuzzer, the VM "
               "test, the README's figures (`readme-figures`), the mutation score (`mutation-score`)",
    "tests": "the test suite (`make test`), one folder per part",
    ".ci": "`run`: what CI runs on a clean clone (the tests, lint-imports, fuzz, soak, bench smoke)",
}


def summary(path: Path) -> str:
    """The first sentence of a module's docstring, in Markdown."""
    doc = ast.get_docstring(ast.parse(path.read_text()))
    if not doc:
        raise ValueError(f"{path.relative_to(REPO)} has no docstring: say what the module is for")
    paragraph = " ".join(doc.strip().split("\n\n")[0].split())
    end = re.search(r"(?<=[.])\s+(?=[A-Z`(])", paragraph)
    first = (paragraph[:end.start()] if end else paragraph).rstrip(":;. ")
    return re.sub(r"``([^`]+)``", r"`\1`", first).replace("|", "\\|")


def package_rows(layer: str, package: str, skip: tuple[str, ...]) -> list[tuple[str, str, str]]:
    root = REPO / package
    rows = [(layer, f"**`{package}/`**", summary(root / "__init__.py"))]
    for entry in sorted(root.iterdir(), key=lambda p: (p.is_dir(), p.name)):
        if entry.name.startswith(".") or entry.name in skip or entry.name == "__pycache__":
            continue
        if entry.is_file() and entry.suffix == ".py" and entry.name != "__init__.py":
            rows.append((layer, f"`{package}/{entry.name}`", summary(entry)))
        elif entry.is_dir() and (entry / "__init__.py").is_file():
            modules = sorted(p.stem for p in entry.glob("*.py") if p.name != "__init__.py")
            where = f"`{package}/{entry.name}/` ({', '.join(modules)})"
            rows.append((layer, where, summary(entry / "__init__.py")))
    return rows


def code_layout() -> str:
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    top_dirs = {line.split("/", 1)[0] for line in tracked.splitlines() if "/" in line}
    python = {package.split("/", 1)[0] for _, package, _ in LAYERS}
    unknown = sorted(top_dirs - python - set(DATA))
    if unknown:
        raise ValueError(f"antishuffle/apps/readme_layout.py: say in DATA what the top-level folders {unknown} hold")
    rows = [row for layer in LAYERS for row in package_rows(*layer)]
    rows += [("data and tools", f"`{name}/`", text) for name, text in DATA.items() if name in top_dirs]
    lines = ["| layer | where | what |", "| --- | --- | --- |"]
    lines += [f"| {layer} | {where} | {what} |" for layer, where, what in rows]
    return "\n".join(lines)
