"""The documentation is true and self-contained: package docstrings list their modules, the
README and docs/ link only files a clone has, docs/metrics.md defines every metric, and
nothing refers to material outside the repository."""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

from antishuffle.apps.metrics import METRIC_NAMES

REPO = Path(__file__).resolve().parents[1]
PACKAGES = sorted(p.parent for root in ("antishuffle", "ecu", "plant_sim") for p in (REPO / root).rglob("__init__.py"))


def _tracked_text_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    out = []
    for name in names:
        path = REPO / name
        if path.is_file() and path.suffix not in (".png", ".blf") and b"\0" not in path.read_bytes()[:4096]:
            out.append(path)
    return out


@pytest.mark.parametrize("package", PACKAGES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_a_package_docstring_lists_what_is_in_it(package):
    doc = ast.get_docstring(ast.parse((package / "__init__.py").read_text())) or ""
    contents = [p.name for p in package.glob("*.py") if p.name not in ("__init__.py", "__main__.py")]
    contents += [f"{p.name}/" for p in package.iterdir() if (p / "__init__.py").is_file()]
    if package.name == "antishuffle":   # apps/ has its own docstring; the base lists its parts
        contents = [c for c in contents if c != "apps/"] + ["antishuffle/apps/"]
    missing = [name for name in contents if name not in doc]
    assert not missing, f"{package.relative_to(REPO)}/__init__.py does not mention {missing}"


def test_nothing_refers_to_material_outside_the_repository():
    outside = re.compile("shared" + "/(docs|paper)|/" + "work/")   # split: this line is not an offender
    offenders = [f"{p.relative_to(REPO)}:{n}" for p in _tracked_text_files()
                 for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1) if outside.search(line)]
    assert not offenders, offenders


@pytest.mark.parametrize("page", [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))],
                         ids=lambda p: p.relative_to(REPO).as_posix())
def test_links_point_to_files_of_the_repository(page):
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text())
    local = [link for link in links if not re.match(r"[a-z]+://", link)]
    assert local or page.name != "README.md", "no link found: the pattern is wrong"
    broken = [link for link in local if not (page.parent / link).resolve().exists()
              or REPO not in (page.parent / link).resolve().parents]
    assert not broken, broken


def test_every_docs_page_the_code_names_exists():
    named = {m for p in _tracked_text_files() for m in re.findall(r"docs/[\w-]+\.md", p.read_text(errors="replace"))}
    assert named, "nothing names a docs/ page"
    assert not [name for name in named if not (REPO / name).is_file()]


def test_docs_metrics_defines_every_metric_compute_metrics_computes():
    text = (REPO / "docs" / "metrics.md").read_text()
    headings = re.findall(r"^### (\w+)( \(defined, not computed yet\))?$", text, flags=re.M)
    computed = {name for name, pending in headings if not pending}
    pending = {name for name, pending in headings if pending}
    assert computed == set(METRIC_NAMES)
    assert not pending & set(METRIC_NAMES), "computed now: drop '(defined, not computed yet)' from docs/metrics.md"
    assert {"shuffle_vs_rigid_rms", "residual_vs_rigid_rms"} <= computed | pending
