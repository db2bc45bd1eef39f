"""The README's numbers come from their sources (docs/readme-figures.toml): the check passes
on the README as it is, fails on a figure edited by hand, on a new number without a source
and on a constant that no longer matches its config; the deterministic sources reproduce;
the README's two set-up commands are the ones the Makefile and CI run."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from antishuffle.apps import readme_figures as rf

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "readme-figures"


def _check(readme: Path) -> list[str]:
    return [str(p) for p in rf.check(readme)]


def test_every_readme_number_has_a_source_and_matches_it():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--check"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("old, new", [
    ("rings at\n  2.82 Hz", "rings at\n  2.83 Hz"),                          # a figure in the prose
    ("| alqt | dry | 0.263 | 0.054 |", "| alqt | dry | 0.263 | 0.050 |"),     # the generated table
    ("≤ 50 Nm and ≤ 3000 Nm/s", "≤ 90 Nm and ≤ 3000 Nm/s"),                   # a constant of config/
])
def test_a_number_edited_by_hand_fails_the_check(tmp_path, old, new):
    text = (REPO / "README.md").read_text()
    assert old in text, f"the test's anchor {old!r} is no longer in README.md"
    edited = tmp_path / "README.md"
    edited.write_text(text.replace(old, new, 1))
    problems = _check(edited)
    assert any("differs from its sources" in p and new.split()[-1] in p for p in problems), problems


def test_a_new_number_without_a_source_fails_the_check(tmp_path):
    text = (REPO / "README.md").read_text()
    edited = tmp_path / "README.md"
    edited.write_text(text.replace("## Design decisions", "The ECU is 42 % faster now.\n\n## Design decisions", 1))
    problems = _check(edited)
    assert any("'42' has no source" in p for p in problems), problems


def test_a_registered_text_that_left_the_readme_is_reported(tmp_path):
    text = (REPO / "README.md").read_text()
    edited = tmp_path / "README.md"
    edited.write_text(text.replace("with a damping ratio of", "and a damping ratio of", 1))
    problems = _check(edited)
    assert any("not found in README.md" in p and "damping ratio" in p for p in problems), problems


def test_the_deterministic_sources_reproduce():
    """simulate, demo, the gain study: re-run now, every README value within its tolerance."""
    # a harness limit, not a figure: the re-runs took 3.5 min on 2 cores at load 2 and 9.5 min
    # beside the VM test (measured); 600 s left no margin
    proc = subprocess.run([sys.executable, str(SCRIPT), "--run-deterministic"], capture_output=True, text=True,
                          timeout=1800)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert re.search(r"[1-9]\d* values compared, 0 drifted", proc.stdout), proc.stdout


# -- the machinery ------------------------------------------------------------------------

def test_lookup_by_path_index_and_item():
    data = {"runs": [{"controller": "none", "x": [1, 2]}, {"controller": "alqt", "x": [3, 4]}]}
    assert rf.lookup(data, "runs.[controller=alqt].x.1", "t") == 4
    assert rf.lookup([{"controller": "alqt", "v": 5}], "[controller=alqt].v", "t") == 5
    with pytest.raises(rf.FigureError, match="no item with controller = flqt"):
        rf.lookup(data, "runs.[controller=flqt].x", "t")
    with pytest.raises(rf.FigureError, match="no 'y'"):
        rf.lookup(data, "runs.0.y", "t")


@pytest.mark.parametrize("tol, committed, fresh, holds", [
    ("digits", 0.054, 0.0549, True), ("digits", 0.054, 0.0552, False),
    ("rel 0.1", 10.0, 10.9, True), ("rel 0.1", 10.0, 11.1, False),
    ("abs 0.5", 1.0, 1.4, True), ("x3", 46.0, 130.0, True), ("x3", 46.0, 140.0, False),
    ("x3", 46.0, 15.0, False),
])
def test_tolerances(tol, committed, fresh, holds):
    value = rf.Value("v", "s:x", fmt=".3f")
    assert rf.Tolerance.parse(tol).holds(committed, fresh, value.last_digit(committed)) is holds


def test_expressions_allow_arithmetic_and_min_max_only():
    values = {"a": 0.300, "b": 0.054}
    value = rf.Value("v", "100 * ($(s:b) / $(s:a) - 1)", fmt=".0f", minus="−")
    assert value.render(value.evaluate(lambda ref: values[ref.split(":")[1]])) == "−82"
    hostile = rf.Value("v", "__import__('os').system('true') + $(s:a)")
    with pytest.raises(rf.FigureError, match="not allowed"):
        hostile.evaluate(lambda ref: 1.0)


def _registry(tmp_path: Path, kind: str) -> rf.Registry:
    (tmp_path / "quoted.json").write_text(json.dumps({"load": 1.0, "cpu": "A", "x": 10.0}))
    (tmp_path / "registry.toml").write_text(f"""
[source.s]
command = "true"
file = "{tmp_path / 'quoted.json'}"
deterministic = {str(kind == 'deterministic').lower()}
load = "load"
machine = "cpu"

[[figure]]
text = "x is {{x}} ms"
x = {{ value = "s:x", format = ".1f", tol = "{'digits' if kind == 'deterministic' else 'x2'}" }}
""")
    return rf.Registry.load(tmp_path / "registry.toml")


@pytest.mark.parametrize("load, cpu, excused", [(1.2, "A", False), (2.5, "A", True), (1.0, "B", True)])
def test_a_timing_drift_is_excused_only_by_a_measured_load_or_another_machine(tmp_path, load, cpu, excused):
    registry = _registry(tmp_path, "timing")
    fresh = tmp_path / "fresh.json"
    fresh.write_text(json.dumps({"load": load, "cpu": cpu, "x": 25.0}))      # 2.5x the quoted 10 ms
    drifts, compared = rf.compare_fresh(registry, {"s": fresh})
    assert compared == 1 and len(drifts) == 1
    assert (drifts[0].excuse is not None) is excused
    assert "25.0" in str(drifts[0]) and "10.0" in str(drifts[0])
    fresh.write_text(json.dumps({"load": load, "cpu": cpu, "x": 15.0}))      # within x2: no drift
    assert rf.compare_fresh(registry, {"s": fresh})[0] == []


def test_a_run_recorded_without_its_load_is_compared_but_never_excused_by_load(tmp_path):
    registry = _registry(tmp_path, "timing")
    fresh = tmp_path / "fresh.json"
    fresh.write_text(json.dumps({"cpu": "A", "x": 25.0}))                    # no load in this run
    drifts, compared = rf.compare_fresh(registry, {"s": fresh})
    assert compared == 1 and len(drifts) == 1 and drifts[0].excuse is None


def test_a_deterministic_drift_is_never_excused(tmp_path):
    registry = _registry(tmp_path, "deterministic")
    fresh = tmp_path / "fresh.json"
    fresh.write_text(json.dumps({"load": 9.0, "cpu": "B", "x": 10.2}))
    drifts, _ = rf.compare_fresh(registry, {"s": fresh})
    assert len(drifts) == 1 and drifts[0].excuse is None


def test_the_two_setup_commands():
    text = (REPO / "README.md").read_text()
    head = text[: text.index("\n## ", text.index("make test"))]
    commands = re.findall(r"^(make \w+)", head, re.M)
    assert commands == ["make demo", "make test"]
    assert "make test" in (REPO / ".ci" / "run").read_text()


def test_the_code_layout_table_lists_every_module_and_goes_stale_with_the_tree():
    from antishuffle.apps.readme_layout import code_layout

    table = code_layout()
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
    assert stale != text
    registry = rf.Registry.load()
    assert rf.render(stale, registry, rf.Resolver(registry))[0] == text
