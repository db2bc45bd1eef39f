"""Bad configuration fails at load with a ConfigError that names the file and the key.

Each case edits a copy of the shipped files in tmp_path (ecu.toml finds vehicle.toml and
roads.toml relative to itself, a scenario finds them in ../, so the whole tree is copied).
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from antishuffle.apps.suites import load_suite
from antishuffle.config.loader import ConfigError
from antishuffle.resources import config_file
from ecu.config import load_ecu_settings
from plant_sim.scenario import load_scenario


@pytest.fixture
def config_dir(tmp_path: Path) -> Path:
    target = tmp_path / "config"
    (target / "scenarios").mkdir(parents=True)
    for name in ("ecu.toml", "vehicle.toml", "roads.toml"):
        shutil.copy(config_file(name), target / name)
    shutil.copy(config_file("scenarios", "paper.toml"), target / "scenarios" / "paper.toml")
    return target


def _edit(path: Path, old: str, new: str) -> Path:
    """Replace the one occurrence of ``old`` (a regular expression, whole line with re.M)."""
    text = path.read_text()
    edited, count = re.subn(old, new, text, flags=re.M)
    assert count == 1, f"pattern {old!r} found {count} times in {path.name}"
    path.write_text(edited)
    return path


def _load_error(loader, path: Path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        loader(path)
    return info.value


def _assert_names(err: ConfigError, path: Path, key: str, reason: str | None = None) -> None:
    assert err.path == path
    assert err.key == key
    message = str(err)
    assert str(path) in message and f"'{key}'" in message, message
    if reason is not None:
        assert re.search(reason, message, flags=re.I), message


def test_copies_load_unchanged(config_dir):
    """The baseline: the unedited copies load, so every failure below is the edit's."""
    settings = load_ecu_settings(config_dir / "ecu.toml")
    assert settings.horizon_steps == 25 and [r.name for r in settings.regimes] == ["dry", "wet", "cobble"]
    assert load_scenario(config_dir / "scenarios" / "paper.toml").schedule.road_ids == ("dry", "wet", "cobble")


ECU_CASES = [
    # (id, pattern, replacement, key, reason)
    ("missing key", r"^forgetting = .*\n", "", "rls.forgetting", "missing"),
    ("missing regime weight", r"^R = 0\.008\n", "", "regimes[0].R", "missing"),
    ("wrong type: string for int", r"^horizon_steps = 25 ", 'horizon_steps = "twenty-five" ',
     "controller.horizon_steps", "integer"),
    ("wrong type: bool for int", r"^horizon_steps = 25 ", "horizon_steps = true ",
     "controller.horizon_steps", "integer"),
    ("wrong type: numeric string", r"^horizon_steps = 25 ", 'horizon_steps = "25" ',
     "controller.horizon_steps", "integer"),
    ("wrong type: float for int", r"^substeps = 2 ", "substeps = 2.0 ", "reference.substeps", "integer"),
    ("wrong type: bool for float", r"^R = 0\.04$", "R = true", "regimes[1].R", "number"),
    ("wrong type: list for float", r"^max_abs_nm = 50\.0 ", "max_abs_nm = [50.0] ",
     "envelope.max_abs_nm", "number"),
    ("safe ramp-out faster than 100 ms", r"^ramp_out_s = 0\.15 ", "ramp_out_s = 0.02 ", "envelope.ramp_out_s",
     "greater than or equal to 0.1"),
    ("thresholds against their roads' order", r"^min_slope = 23\.6$", "min_slope = 5.0", "regimes[0].min_slope",
     "keep the order of their road models"),
    ("wrong type: weight entries", r"^Q = \[10\.0, 100\.0, 200\.0\]", 'Q = ["ten", 100.0, 200.0]',
     "regimes[1].Q", None),
    ("R = 0", r"^R = 0\.008$", "R = 0.0", "regimes[0].R", "positive definite"),
    ("R < 0", r"^R = 0\.04$", "R = -0.04", "regimes[1].R", "positive definite"),
    # every number must be finite: TOML spells inf and nan, and gt=0 alone lets inf through
    ("R = nan", r"^R = 0\.1$", "R = nan", "regimes[2].R", "finite number"),
    ("R = inf", r"^R = 0\.1$", "R = inf", "regimes[2].R", "finite number"),
    ("unbounded torque", r"^max_abs_nm = 50\.0 ", "max_abs_nm = inf ", "envelope.max_abs_nm", "finite number"),
    ("unbounded rate", r"^max_rate_nm_s = 3000\.0 ", "max_rate_nm_s = inf ", "envelope.max_rate_nm_s",
     "finite number"),
    ("infinite filter", r"^filter_time_constant_s = 0\.05 ", "filter_time_constant_s = inf ",
     "friction_estimator.filter_time_constant_s", "finite number"),
    ("infinite covariance", r"^max_covariance = 1\.0e4$", "max_covariance = inf", "rls.max_covariance",
     "finite number"),
    ("infinite sigma", r"engine_speed_rad_s = 0\.5,", "engine_speed_rad_s = inf,",
     "kalman.process_sigma.engine_speed_rad_s", "finite number"),
    ("infinite slope bound", r"^slope_bounds = .*$", "slope_bounds = [0.5, inf]", "rls.slope_bounds[1]",
     "finite number"),
    ("Q with a negative entry", r"^Q = \[25\.0, 200\.0, 50\.0\]", "Q = [25.0, -200.0, 50.0]",
     "regimes[0].Q", "positive semidefinite"),
    ("Q indefinite with positive diagonal", r"^Q = \[5\.0, 5\.0, 500\.0\]",
     "Q = [[5.0, 10.0, 0.0], [10.0, 5.0, 0.0], [0.0, 0.0, 500.0]]", "regimes[2].Q", "positive semidefinite"),
    ("Q not symmetric", r"^Q = \[5\.0, 5\.0, 500\.0\]",
     "Q = [[5.0, 1.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 500.0]]", "regimes[2].Q", "symmetric"),
    ("F indefinite", r"^F = \[80\.0, 300\.0, 3000\.0\]", "F = [80.0, 300.0, -1.0]",
     "regimes[1].F", "positive semidefinite"),
    ("negative horizon", r"^horizon_steps = 25 ", "horizon_steps = -5 ", "controller.horizon_steps",
     "greater than or equal to 1"),
    ("zero horizon", r"^horizon_steps = 25 ", "horizon_steps = 0 ", "controller.horizon_steps", None),
    ("unknown key", r"^horizon_steps = 25 .*$", "horizon_steps = 25\nhorizon = 30",
     "controller.horizon", "unknown key"),
    ("unknown key in a regime", r"^R = 0\.1$", "R = 0.1\nRr = 0.1", "regimes[2].Rr", "unknown key"),
    ("unknown section", r"\A", "[controler]\nhorizon_steps = 5\n", "controler", "unknown key"),
    ("unknown road in a regime", r'^road_model = "wet"$', 'road_model = "ice"', "regimes[1].road_model",
     "unknown road 'ice'"),
    ("forgetting above 1", r"^forgetting = 0\.85 ", "forgetting = 1.5 ", "rls.forgetting", None),
    ("unordered slope bounds", r"^slope_bounds = .*$", "slope_bounds = [80.0, 0.5]", "rls.slope_bounds", "low < high"),
]


@pytest.mark.parametrize(("pattern", "replacement", "key", "reason"),
                         [case[1:] for case in ECU_CASES], ids=[case[0] for case in ECU_CASES])
def test_bad_ecu_config_names_file_and_key(config_dir, pattern, replacement, key, reason):
    path = _edit(config_dir / "ecu.toml", pattern, replacement)
    _assert_names(_load_error(load_ecu_settings, path), path, key, reason)


def test_toml_syntax_error_names_the_file_and_line(config_dir):
    path = _edit(config_dir / "ecu.toml", r"^dwell_s = 0\.06 ", "dwell_s = 0.06 0.07 ")
    err = _load_error(load_ecu_settings, path)
    assert err.path == path and err.key == ""
    line = 1 + path.read_text().splitlines().index(next(
        ln for ln in path.read_text().splitlines() if ln.startswith("dwell_s")))
    assert str(path) in str(err) and "TOML syntax error" in str(err) and f"line {line}" in str(err), str(err)


@pytest.mark.parametrize("loader", [load_ecu_settings, load_scenario, load_suite], ids=["ecu", "scenario", "suite"])
@pytest.mark.parametrize("content", [b"\xff\xfe[x]\n", bytes(range(256)) * 12], ids=["bad-utf8", "binary"])
def test_a_file_that_is_not_utf8_is_one_config_error(tmp_path, loader, content):
    """tomllib decodes the whole file before it parses: a binary file raised UnicodeDecodeError."""
    path = tmp_path / "x.toml"
    path.write_bytes(content)
    err = _load_error(loader, path)
    assert err.path == path and err.key == "" and len(err.problems) == 1
    assert "not UTF-8 text" in str(err) and "\n" not in str(err), str(err)


def test_a_file_that_cannot_be_read_is_one_config_error(tmp_path):
    """Any OSError but the two named ones (here: a path through a file) was a traceback."""
    (tmp_path / "plain").write_text("")
    path = tmp_path / "plain" / "x.toml"
    err = _load_error(load_ecu_settings, path)
    assert err.path == path and str(err) == f"{path}: cannot read the file: Not a directory", str(err)


def test_error_in_the_vehicle_file_names_that_file(config_dir):
    vehicle = _edit(config_dir / "vehicle.toml", r"^mass_kg = 1420\.0$", "mass_kg = -1420.0")
    _assert_names(_load_error(load_ecu_settings, config_dir / "ecu.toml"), vehicle, "mass_kg", "greater than 0")


def test_error_in_the_roads_file_names_the_road(config_dir):
    roads = _edit(config_dir / "roads.toml", r"^b = 10\.0$", "b = 0.0")
    _assert_names(_load_error(load_ecu_settings, config_dir / "ecu.toml"), roads, "roads.wet.b", None)


def test_missing_referenced_file_is_named_by_the_file_and_key_that_name_it(config_dir):
    path = _edit(config_dir / "ecu.toml", r'^roads_file = "roads.toml" ', 'roads_file = "surfaces.toml" ')
    err = _load_error(load_ecu_settings, path)
    _assert_names(err, path, "controller.roads_file", "'surfaces.toml' is .*surfaces.toml, which does not exist")


SCENARIO_CASES = [
    ("unknown road", r'^road = "wet"$', 'road = "ice"', "road_sequence[1].road", "unknown road 'ice'"),
    ("missing key", r"^duration_s = 10\.0\n", "", "duration_s", "missing"),
    ("wrong type", r"^initial_speed_m_s = 5\.0 ", 'initial_speed_m_s = "fast" ', "initial_speed_m_s", None),
    ("wrong type: bool for float", r"^initial_torque_nm = 15\.0$", "initial_torque_nm = false",
     "initial_torque_nm", "number"),
    ("wrong type: string for bool", r"^enabled = true$", 'enabled = "yes"', "noise.enabled", "boolean"),
    ("unknown key", r"^initial_torque_nm = 15\.0$", "initial_torque_nm = 15.0\ninitial_gear = 2",
     "initial_gear", "unknown key"),
    ("unknown event kind", r'^kind = "raised_cosine"\n(?=at_s = 2\.5)', 'kind = "sine"\n',
     "demand.events[1].kind", None),
    ("nan torque", r"^initial_torque_nm = 15\.0$", "initial_torque_nm = nan", "initial_torque_nm", "finite number"),
    ("infinite speed", r"^initial_speed_m_s = 5\.0 ", "initial_speed_m_s = inf ", "initial_speed_m_s",
     "finite number"),
    ("infinite duration", r"^duration_s = 10\.0$", "duration_s = inf", "duration_s", "finite number"),
    ("nan demand", r"^initial_nm = 15\.0$", "initial_nm = nan", "demand.initial_nm", "finite number"),
    ("infinite tip-in", r"^to_nm = 90\.0\n(?=\n\[\[demand\.events\]\]\nkind = \"raised_cosine\"\nat_s = 2\.5)",
     "to_nm = inf\n", "demand.events[0].to_nm", "finite number"),
    ("nan event duration",
     r"^duration_s = 0\.5\n(?=to_nm = 15\.0\n\n\[\[demand\.events\]\]\nkind = \"step\"\nat_s = 3\.64)",
     "duration_s = nan\n", "demand.events[1].duration_s", "finite number"),
    ("infinite sensor noise", r"^wheel_speed_sigma_rad_s = 0\.02 ", "wheel_speed_sigma_rad_s = inf ",
     "noise.wheel_speed_sigma_rad_s", "finite number"),
    ("infinite mass", r"\A", "vehicle = { mass_kg = inf }\n", "vehicle.mass_kg", "finite number"),
    ("negative seed", r"^seed = 1$", "seed = -5", "noise.seed", "greater than or equal to 0"),
    ("plant step beyond RK4's accuracy", r"^plant_step_s = 0\.0005 ", "plant_step_s = 0.002 ", "plant_step_s",
     "less than or equal to 0.001"),
    ("more plant steps than a trace holds", r"^duration_s = 10\.0$", "duration_s = 1e12", "duration_s",
     r"2e\+15 plant steps of 0\.0005 s; .* at most 7,200,000 \(3600 s at this step\)"),
]


@pytest.mark.parametrize(("pattern", "replacement", "key", "reason"),
                         [case[1:] for case in SCENARIO_CASES], ids=[case[0] for case in SCENARIO_CASES])
def test_bad_scenario_names_file_and_key(config_dir, pattern, replacement, key, reason):
    path = _edit(config_dir / "scenarios" / "paper.toml", pattern, replacement)
    _assert_names(_load_error(load_scenario, path), path, key, reason)


SCENARIO_RULE_CASES = [
    # rules across keys, reported at the key that breaks them
    ("road after the end", r"^from_s = 6\.68$", "from_s = 12.0", "road_sequence[2].from_s",
     r"12 s is at or after the end of the run \(duration_s = 10 s\)"),
    ("event after the end", r"^at_s = 9\.18$", "at_s = 10.5", "demand.events[5].at_s",
     r"10\.5 s is at or after the end of the run.*the raised_cosine would never happen"),
    ("tip-in after the end", r"\Z", '\n[[demand.events]]\nkind = "step"\nat_s = 12.0\nto_nm = 120.0\n',
     "demand.events[6].at_s", r"12 s is at or after the end of the run.*the step would never happen"),
    ("overlapping events", r"^at_s = 3\.64$", "at_s = 2.8", "demand.events[2].at_s",
     r"2\.8 s is before events\[1\] ends \(3 s\)"),
    ("roads out of order", r"^from_s = 6\.68$", "from_s = 3.0", "road_sequence[2].from_s",
     r"not after the previous segment's start \(3\.34 s\)"),
    ("first road not at 0", r"^from_s = 0\.0$", "from_s = 0.5", "road_sequence[0].from_s", "must start at 0"),
    ("time and distance mixed", r"^from_s = 3\.34$", "from_m = 20.0", "road_sequence[1].from_m",
     "use from_s in every segment"),
    ("a step with a duration", r"^to_nm = 90\.0\n(?=\n\[\[demand\.events\]\]\nkind = \"raised_cosine\"\nat_s = 2\.5)",
     "to_nm = 90.0\nduration_s = 0.2\n", "demand.events[0].duration_s", "a step has no duration_s"),
    ("missing referenced file", r"\A", 'vehicle_file = "vehicle.toml"\n', "vehicle_file",
     r"'vehicle\.toml' is .*/scenarios/vehicle\.toml, which does not exist"),
]


@pytest.mark.parametrize(("pattern", "replacement", "key", "reason"),
                         [case[1:] for case in SCENARIO_RULE_CASES], ids=[case[0] for case in SCENARIO_RULE_CASES])
def test_scenario_rules_across_keys_name_the_key(config_dir, pattern, replacement, key, reason):
    path = _edit(config_dir / "scenarios" / "paper.toml", pattern, replacement)
    err = _load_error(load_scenario, path)
    _assert_names(err, path, key, reason)
    assert len(err.problems) == 1, str(err)


def test_a_scenario_with_three_errors_lists_three_errors_each_with_its_key(config_dir):
    """A type error, a road after the end and a tip-in after the end: all three, at once."""
    path = config_dir / "scenarios" / "paper.toml"
    _edit(path, r"^seed = 1$", "seed = 1.5")
    _edit(path, r"^from_s = 6\.68$", "from_s = 11.0")
    _edit(path, r"^at_s = 9\.18$", "at_s = 10.0")
    err = _load_error(load_scenario, path)
    assert [(p.path, p.key) for p in err.problems] == [
        (path, "road_sequence[2].from_s"), (path, "demand.events[5].at_s"), (path, "noise.seed")], str(err)
    assert "got 1.5" in err.problems[2].reason
    lines = str(err).splitlines()
    assert len(lines) == 3 and all(line.startswith(f"{path}: key '") for line in lines), str(err)
    assert "more problem" not in str(err)


def test_problems_of_the_scenario_and_of_the_files_it_names_come_together(config_dir):
    scenario = _edit(config_dir / "scenarios" / "paper.toml", r"^road = \"wet\"$", 'road = "ice"')
    _edit(scenario, r"\A", 'vehicle_file = "../vehicle.toml"\nroads_file = "../roads.toml"\n')
    vehicle = _edit(config_dir / "vehicle.toml", r"^mass_kg = 1420\.0$", "mass_kg = -1420.0")
    err = _load_error(load_scenario, scenario)
    assert [(p.path, p.key) for p in err.problems] == [
        (vehicle.resolve(), "mass_kg"), (scenario, "road_sequence[1].road")], str(err)


def test_a_copied_scenario_loads_anywhere(tmp_path):
    """Shipped scenarios name no vehicle or roads file: the shipped ones are used wherever
    the copy lives."""
    copy = tmp_path / "elsewhere" / "my.toml"
    copy.parent.mkdir()
    shutil.copy(config_file("scenarios", "paper.toml"), copy)
    assert load_scenario(copy).params == load_scenario("paper").params


def test_unknown_key_suggests_the_known_one(config_dir):
    path = _edit(config_dir / "scenarios" / "paper.toml", r"^initial_torque_nm = 15\.0$", "initial_torqe_nm = 15.0")
    err = _load_error(load_scenario, path)
    assert {p.key: p.reason for p in err.problems} == {
        "initial_torqe_nm": "unknown key (did you mean 'initial_torque_nm'?)",
        "initial_torque_nm": "missing required key"}


def test_scenario_syntax_error(config_dir):
    path = _edit(config_dir / "scenarios" / "paper.toml", r"^\[demand\]$", "[demand")
    err = _load_error(load_scenario, path)
    assert err.path == path and "TOML syntax error" in str(err)


def test_loaded_weights_are_the_matrices_of_table_one(config_dir):
    """Diagonal and full-matrix forms give the same weight."""
    _edit(config_dir / "ecu.toml", r"^Q = \[5\.0, 5\.0, 500\.0\]",
          "Q = [[5.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 500.0]]")
    cobble = load_ecu_settings(config_dir / "ecu.toml").regime("cobble")
    assert np.array_equal(cobble.output_weight, np.diag([5.0, 5.0, 500.0]))
    assert cobble.input_weight.shape == (1, 1) and cobble.input_weight[0, 0] == 0.1


def test_a_suite_copied_away_from_its_files_names_each_missing_one_at_its_key(tmp_path):
    copy = tmp_path / "elsewhere" / "suite.toml"
    copy.parent.mkdir()
    copy.write_text(config_file("suites", "test.toml").read_text().replace('"cobble"]', '"cobble", "ice"]'))
    with pytest.raises(ConfigError) as info:
        load_suite(copy)
    assert [(p.path, p.key) for p in info.value.problems] == [(copy, "vehicle_file"), (copy, "roads_file")], \
        str(info.value)
    assert all("does not exist" in p.reason for p in info.value.problems)
    shutil.copy(config_file("vehicle.toml"), tmp_path / "vehicle.toml")
    shutil.copy(config_file("roads.toml"), tmp_path / "roads.toml")
    with pytest.raises(ConfigError) as info:
        load_suite(copy)
    assert [(p.key, p.reason.split(" (")[0]) for p in info.value.problems] == [("roads[3]", "unknown road 'ice'")]


@pytest.mark.parametrize(("pattern", "replacement", "key", "reason", "fixed"), [
    # near standstill the held slip denominator leaves the tyre little grip: the speed is the fix
    (r"^initial_speed_m_s = 5\.0 ", "initial_speed_m_s = 0.01 ", "initial_speed_m_s",
     r"the first road \(dry\) carries -5\.2 to 10\.1 Nm at 0\.01 m/s, not 15 Nm: give at least 0\.015 m/s",
     "initial_speed_m_s = 0.015 "),
    (r"^initial_speed_m_s = 5\.0 ", "initial_speed_m_s = 1e-6 ", "initial_speed_m_s", "give at least 0.015 m/s",
     "initial_speed_m_s = 0.015 "),
    # beyond the road's peak at every speed: only the torque can change
    (r"^initial_torque_nm = 15\.0$", "initial_torque_nm = 600.0", "initial_torque_nm",
     r"carries -194\.6 to 244\.4 Nm at 5 m/s, not 600 Nm \(nor at any speed\)", "initial_torque_nm = 244.0"),
], ids=["slow", "standing", "beyond the peak"])
def test_a_start_the_road_cannot_carry_names_the_key_and_a_value_that_works(config_dir, pattern, replacement, key,
                                                                            reason, fixed):
    """Found at load, not as a ValueError of the plant's first step; the suggested value loads."""
    path = _edit(config_dir / "scenarios" / "paper.toml", pattern, replacement)
    err = _load_error(load_scenario, path)
    _assert_names(err, path, key, reason)
    assert len(err.problems) == 1, str(err)
    assert load_scenario(_edit(path, "^" + re.escape(replacement), fixed)).initial_torque_nm <= 244.0


def _small_scenario(folder: Path, duration_s: float, plant_step_s: float, event_at_s: float) -> Path:
    """One road and one tip-in: a run only the ECU period can make impossible."""
    path = folder / "small.toml"
    path.write_text(f'name = "small"\nduration_s = {duration_s}\nplant_step_s = {plant_step_s}\n'
                    f'initial_speed_m_s = 5.0\ninitial_torque_nm = 15.0\n'
                    f'[[road_sequence]]\nroad = "dry"\nfrom_s = 0.0\n'
                    f'[demand]\ninitial_nm = 15.0\n'
                    f'[[demand.events]]\nkind = "step"\nat_s = {event_at_s}\nto_nm = 90.0\n')
    return path


@pytest.mark.parametrize(("duration_s", "plant_step_s", "event_at_s", "key", "reason"), [
    (0.01, 0.0005, 0.0, "duration_s", r"0\.01 s is shorter than one ECU period \(0\.02 s\): give at least 0\.02 s"),
    (1.0, 0.0007, 0.3, "plant_step_s", r"0\.0007 s does not divide the ECU period \(0\.02 s\).*e\.g\. 0\.0005 s"),
    # rounded to whole periods (half to even, 25.45 -> 25) the run ends at 0.5 s: the step never happens
    (0.509, 0.0005, 0.505, "demand.events[0].at_s",
     r"0\.505 s is after the run's last ECU period ends: duration_s = 0\.509 s .* to 0\.5 s; give duration_s of "
     r"at least 0\.52 s"),
], ids=["shorter than a period", "step does not divide", "event in the dropped tail"])
def test_a_run_the_ecu_period_cannot_cut_names_the_scenario_key(tmp_path, duration_s, plant_step_s, event_at_s, key,
                                                                reason):
    path = _small_scenario(tmp_path, duration_s, plant_step_s, event_at_s)
    scenario = load_scenario(path)          # valid on its own: the period is the ECU's
    with pytest.raises(ConfigError) as info:
        scenario.periods(0.02)
    _assert_names(info.value, path, key, reason)
    assert len(info.value.problems) == 1, str(info.value)
    assert load_scenario(_small_scenario(tmp_path, 0.52, 0.0005, event_at_s)).periods(0.02) == (26, 40)


def test_an_ecu_period_that_is_no_whole_number_of_plant_steps_names_the_ecu_key(config_dir):
    scenario = load_scenario(config_dir / "scenarios" / "paper.toml")
    ecu = config_dir / "ecu.toml"
    with pytest.raises(ConfigError) as info:
        scenario.periods(0.0203, (ecu, "controller.period_s"))
    _assert_names(info.value, ecu, "controller.period_s", r"0\.0203 s is not a whole number of plant steps "
                                                          r"\(0\.0005 s, plant_step_s of .*paper\.toml\)")
    assert scenario.periods(0.02, (ecu, "controller.period_s")) == (500, 40)


def test_a_shortened_copy_runs_its_prefix(config_dir):
    """Warm-up and tests run a prefix of a scenario (dataclasses.replace of duration_s): its
    later events and roads are cut on purpose, not a tail the rounding drops."""
    import dataclasses

    prefix = dataclasses.replace(load_scenario(config_dir / "scenarios" / "paper.toml"), duration_s=2.4)
    assert prefix.periods(0.02) == (120, 40)
