"""The bench's JSON carries every figure and target of the performance issue, and the README's
performance table is generated from it: a drift of the committed run's figures, or a hand
edit of the table, fails the README check.  No timing is asserted here: the figures are the
bench's (docs/measured/bench.json), these tests check their bookkeeping."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from antishuffle.apps import readme_figures as rf
from antishuffle.apps.bench import soak_outliers, suite

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "docs" / "measured" / "bench.json"
ISSUE_CONFIGS = ("no-load-normal", "no-load-fifo", "load-fifo")   # idle normal, idle FIFO, loaded FIFO


@pytest.fixture(scope="module")
def bench() -> dict:
    return json.loads(BENCH.read_text())


def test_the_committed_bench_has_the_issue_figures(bench):
    for name in ISSUE_CONFIGS:
        config = bench["bus"]["configs"][name]
        assert all(isinstance(config["service_cycle_us"][k], float) for k in ("p50", "p99", "max")), name
        stages = config["stages_us"]
        assert {"decode", "monitor", "plausibility", "step", "envelope", "encode", "send", "status", "stats"} <= set(
            stages), (name, sorted(stages))
        assert all(stages[s]["p50"] <= stages[s]["p99"] <= stages[s]["max"] for s in stages), name
        assert bench["bus"]["derived"]["cycle_over_step"][name] > 0
    assert bench["startup"]["cold_s"] > 0 and bench["startup"]["warm_s"] > 0
    assert not bench["quick"] and set(bench["sections"]) == set(suite.SECTIONS)
    assert bench["measured_at"].endswith("UTC")


def test_every_target_is_in_the_committed_bench_with_a_verdict(bench):
    """The committed run has every target of suite.TARGETS (a target added since would need
    a new run), each met or not met, and its verdict follows from its measured value."""
    rows = {row["figure"]: row for row in bench["targets"]}
    assert list(rows) == [t[0] for t in suite.TARGETS]
    for label, path, op, target, _unit in suite.TARGETS:
        row = rows[label]
        assert row["met"] in (True, False), label
        value = suite._lookup(bench, path)
        assert value == row["measured"], label
        assert row["met"] is (value <= target if op == "<=" else value >= target), label
    recomputed = suite.target_rows(bench)
    assert recomputed == bench["targets"]


def _soak_report(duration_s: float, cycles_over: int, steps_over: int) -> dict:
    return {"measured_at": "2026-12-15 12:02 UTC", "command": "python -m antishuffle.apps.bench.soak --duration 600",
            "duration_s": duration_s, "cycles": int(duration_s * 50), "realtime_priority": 50,
            "answers": {"late": 0, "missed_period": 0}, "problems": [], "excused": [],
            "outliers": {"limit_ms": 2.0, "cycles_over": cycles_over, "steps_over": steps_over,
                         "cycle_max_us": 2500.0 if cycles_over else 900.0, "step_max_us": 400.0,
                         "own_work_over_limit": cycles_over, "probe_stalls": {"count": 1, "max_ms": 3.0},
                         "slowest_over_limit": [{"t_s": 1.0, "cycle_us": 2500.0, "cpu_us": 2490.0,
                                                 "stages_us": {"receive": 9000.0, "send": 2300.0, "step": 40.0}}]
                         * cycles_over}}


def _soak_targets(soak: dict) -> dict:
    results = {"soak": soak}
    return {row["figure"]: row["met"] for row in suite.target_rows(results) if "soak" in row["figure"]}


def test_the_outlier_target_counts_only_a_soak_of_its_length():
    short = soak_outliers.summary(_soak_report(60.0, 0, 0))
    assert short["cycles_over_limit"] == 0 and short["cycles_over_limit_in_target_soak"] is None
    assert set(_soak_targets(short).values()) == {None}            # 60 s says nothing of 10 minutes
    assert set(_soak_targets(soak_outliers.summary(_soak_report(600.0, 0, 0))).values()) == {True}
    verdicts = _soak_targets(soak_outliers.summary(_soak_report(600.0, 3, 0)))
    assert sorted(verdicts.values()) == [False, True]               # cycles beyond 2 ms; no step
    assert soak_outliers.run(quick=True)["skipped"].startswith("not run with --quick")


def test_the_soak_row_names_when_and_how_it_was_measured_and_where_the_time_went():
    row = rf._soak_row(soak_outliers.summary(_soak_report(600.0, 3, 0)), lambda x: f"{x:.0f} µs",
                       lambda *names: "**partly met**")
    assert "2026-12-15 12:02 UTC" in row[0] and "--duration 600" in row[0]
    assert "3 of 30000 cycles" in row[1] and "in the send stage" in row[1]    # receive is waiting, not work
    assert row[3] == "**not met**"
    skipped = rf._soak_row(soak_outliers.run(quick=True), str, lambda *names: "not measured")
    assert skipped[1].startswith("not run") and skipped[3] == "not measured"


def _render_with(registry: rf.Registry, bench: dict, tmp_path: Path) -> str:
    path = tmp_path / "bench.json"
    path.write_text(json.dumps(bench))
    text = (REPO / "README.md").read_text()
    return rf.render(text, registry, rf.Resolver(registry, {"bench": path}))[0]


@pytest.mark.parametrize("where, factor", [
    (("bus", "configs", "no-load-fifo", "service_cycle_us", "p99"), 2.0),
    (("startup", "cold_s"), 0.5),
    (("soak", "cycles_over_limit"), None),
])
def test_the_performance_table_drifts_with_the_bench_json(bench, tmp_path, where, factor):
    """The committed bench renders the README as it is; change one figure of it and the
    table the check expects changes, so the committed README no longer passes."""
    registry = rf.Registry.load()
    text = (REPO / "README.md").read_text()
    assert _render_with(registry, bench, tmp_path) == text
    changed = copy.deepcopy(bench)
    node = changed
    for key in where[:-1]:
        node = node[key]
    node[where[-1]] = node[where[-1]] * factor if factor else node[where[-1]] + 7
    changed["targets"] = suite.target_rows(changed)
    rendered = _render_with(registry, changed, tmp_path)
    assert rendered != text
    block = rendered[rendered.index("<!-- BEGIN performance-table"):rendered.index("<!-- END performance-table")]
    assert block not in text


def test_a_hand_edit_of_the_performance_table_fails_the_check(tmp_path):
    text = (REPO / "README.md").read_text()
    start = text.index("<!-- BEGIN performance-table")
    row = next(line for line in text[start:].splitlines() if line.startswith("| ECU service cycle"))
    edited_row = row.replace("**not met**", "met") if "**not met**" in row else row.replace("| met |", "| **not met** |")
    assert edited_row != row
    edited = tmp_path / "README.md"
    edited.write_text(text.replace(row, edited_row, 1))
    problems = [str(p) for p in rf.check(edited)]
    assert any("differs from its sources" in p for p in problems), problems


def test_the_performance_doc_tables_follow_the_bench_json(bench, tmp_path):
    """docs/performance.md's stage and target tables are the committed run's; another run's
    figures make other tables (so the README check, which checks them too, fails)."""
    registry = rf.Registry.load()
    doc = REPO / "docs" / "performance.md"
    assert rf.render_document(doc, rf.Resolver(registry)) == (doc.read_text(), [])
    changed = copy.deepcopy(bench)
    changed["bus"]["configs"]["load-fifo"]["stages_us"]["send"]["p50"] *= 3
    changed["bus"]["configs"]["load-fifo"]["rx_tx_ms"]["p99"] = 0.25
    changed["targets"] = suite.target_rows(changed)
    path = tmp_path / "bench.json"
    path.write_text(json.dumps(changed))
    text, problems = rf.render_document(doc, rf.Resolver(registry, {"bench": path}))
    assert not problems and text != doc.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| RX->TX p99, loaded, SCHED_FIFO"))
    assert "0.25 ms" in row and row.endswith("| met |")
