"""Scenario suites (antishuffle/suites.py): the shipped train and test suites are what their
descriptions generate, load as ordinary scenarios, cover what the descriptions state, and
share nothing with each other or with `paper`."""

from __future__ import annotations

import re

import pytest

from antishuffle.config.loader import ConfigError
from antishuffle.resources import config_file
from antishuffle.apps.suites import check, draw_scenario, generate, load_suite, summary
from plant_sim.scenario import load_scenario


@pytest.mark.parametrize("name", ["train", "test"])
def test_shipped_suite_is_what_its_description_generates(name):
    suite = load_suite(name)
    assert check(suite) == []
    assert len(suite.scenario_paths()) == suite.config.count


@pytest.mark.parametrize("name", ["train", "test"])
def test_shipped_suite_covers_its_distributions(name):
    suite = load_suite(name)
    cfg = suite.config
    s = summary(suite)
    assert set(s["segments_per_road"]) == set(cfg.roads)
    assert s["changes_during_tip_in"] >= 3
    assert set(s["event_shapes"]) == {"step", "ramp", "raised_cosine"}
    for path in suite.scenario_paths():
        sc = load_scenario(path)
        assert cfg.mass_kg.min <= sc.params.mass_kg <= cfg.mass_kg.max
        assert cfg.initial_speed_m_s.min <= sc.initial_speed_m_s <= cfg.initial_speed_m_s.max
        assert len(sc.demand.tip_ins_s()) >= cfg.cycles[0]
        # no road twice in a row, every tip-in well inside the run
        assert all(a != b for a, b in zip(sc.schedule.road_ids, sc.schedule.road_ids[1:]))
        assert sc.demand.tip_ins_s()[-1] + 1.8 < sc.duration_s


def test_train_and_test_are_disjoint_and_paper_is_in_neither():
    train, test = load_suite("train"), load_suite("test")
    assert train.config.seed != test.config.seed
    texts = {p.read_text().split("\n", 2)[2] for p in train.scenario_paths()}
    assert not texts & {p.read_text().split("\n", 2)[2] for p in test.scenario_paths()}
    paper = config_file("scenarios", "paper.toml")
    names = {p.stem for p in train.scenario_paths()} | {p.stem for p in test.scenario_paths()}
    assert "paper" not in names and paper.parent not in {train.directory, test.directory}


def test_generation_is_deterministic_and_per_scenario(tmp_path):
    src = config_file("suites", "train.toml")
    text = src.read_text().replace('"../vehicle.toml"', f'"{config_file("vehicle.toml")}"').replace(
        '"../roads.toml"', f'"{config_file("roads.toml")}"').replace("count = 24", "count = 3")
    (tmp_path / "train.toml").write_text(text)
    suite = load_suite(tmp_path / "train.toml")
    first = [p.read_text() for p in generate(suite)]
    assert [p.read_text() for p in generate(suite)] == first
    assert check(suite) == []
    # scenario k does not depend on how many are drawn: the 3 are the first 3 of the 24
    shipped = load_suite("train")
    assert [draw_scenario(shipped, k)["demand"] for k in range(3)] == [draw_scenario(suite, k)["demand"]
                                                                       for k in range(3)]
    (suite.directory / "train-01.toml").write_text(first[1].replace("seed = ", "seed = 9"))
    assert any("train-01.toml: differs" in problem for problem in check(suite))


def test_a_bad_description_names_the_key(tmp_path):
    text = config_file("suites", "train.toml").read_text().replace("max = 1800.0", "max = 900.0")
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"key 'mass_kg': .*min must not exceed max"):
        load_suite(tmp_path / "bad.toml")


def _train_copy(tmp_path, old: str, new: str, count: int = 3):
    """config/suites/train.toml in tmp_path with its files named absolutely, ``old`` -> ``new``."""
    text = config_file("suites", "train.toml").read_text().replace(
        '"../vehicle.toml"', f'"{config_file("vehicle.toml")}"').replace(
        '"../roads.toml"', f'"{config_file("roads.toml")}"').replace("count = 24", f"count = {count}")
    assert old in text, old
    path = tmp_path / "train.toml"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize(("old", "new", "key", "reason"), [
    # each was written into scenario files that did not load, or a traceback
    ("hold_s = { min = 2.0,", "hold_s = { min = -3.0,", "hold_s.min", "must not be negative, got -3"),
    ("change_after_tip_in_s = { min = 0.1,", "change_after_tip_in_s = { min = -5.0,", "change_after_tip_in_s.min",
     "must not be negative"),
    ("change_after_tip_in_s = { min = 0.1, max = 0.5 }", "change_after_tip_in_s = { min = 0.1, max = 2.5 }",
     "change_after_tip_in_s.max", r"must be at most hold_s\.min \(2 s\)"),
    ("max = 1800.0", "max = inf", "mass_kg.max", "finite number"),          # an OverflowError in Uniform.draw
    ("initial_speed_m_s = { min = 3.0, max = 12.0 }", "initial_speed_m_s = { min = 3.0, max = 1e9 }",
     "initial_speed_m_s.max", "at most 100 m/s"),
    ("base_torque_nm = { min = 8.0, max = 30.0 }", "base_torque_nm = { min = 8.0, max = 1e6 }", "base_torque_nm.max",
     r"1e\+06 Nm has no quasi-static start on wet at 12 m/s with 1150 kg \(it carries at most 149\.5 Nm"),
], ids=["negative hold", "change before the tip-in", "change after the tip-out", "infinite mass", "huge speed",
        "base torque no road carries"])
def test_a_draw_that_would_write_a_bad_scenario_is_named_at_the_suite_key(tmp_path, old, new, key, reason):
    path = _train_copy(tmp_path, old, new)
    with pytest.raises(ConfigError) as info:
        load_suite(path)
    assert [(p.path, p.key) for p in info.value.problems] == [(path, key)], str(info.value)
    assert re.search(reason, info.value.reason), info.value.reason
    assert not (tmp_path / "train").exists()


def test_generate_writes_nothing_unless_every_scenario_loads(tmp_path):
    """A suite its checks let through but whose scenarios do not load (runs longer than a
    trace holds) names the suite, leaves the files generated before, and no staging folder."""
    good = generate(load_suite(_train_copy(tmp_path, "count = 3", "count = 3")))
    before = [p.read_text() for p in good]
    path = _train_copy(tmp_path, "gap_s = { min = 0.3, max = 0.8 }", "gap_s = { min = 4000.0, max = 4000.0 }")
    with pytest.raises(ConfigError) as info:
        generate(load_suite(path))
    assert info.value.path == path and info.value.key == ""
    assert re.search(r"scenario 0 it generates does not load \(duration_s: .* plant steps", info.value.reason)
    assert [p.read_text() for p in sorted((tmp_path / "train").iterdir())] == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train", "train.toml"]
