"""scripts/mutation-score's bookkeeping: each mutant to its module, timeouts as kills, every
other verdict against the score; the modules are the ones pyproject.toml names."""

from __future__ import annotations

from pathlib import Path

import pytest

from antishuffle.apps.mutation_score import module_of, mutmut_config, parse_results, scores

MODULES = ["antishuffle/bus/codec.py", "antishuffle/bus/monitor.py", "ecu/envelope.py", "ecu/calibration/checks.py"]

RESULTS = """\
    antishuffle.bus.codec.xǁMessageCodecǁdecode__mutmut_1: killed
    antishuffle.bus.codec.xǁMessageCodecǁdecode__mutmut_2: survived
    antishuffle.bus.codec.x_classify_counter__mutmut_7: timeout
    antishuffle.bus.monitor.xǁReceiveMonitorǁupdate__mutmut_3: no tests
    ecu.envelope.xǁOutputEnvelopeǁapply__mutmut_1: killed
    ecu.calibration.checks.x_check_value__mutmut_12: suspicious
    ecu.calibration.checks.x_check_value__mutmut_13: not checked
    ecu.kalman.x_step__mutmut_1: survived
"""


def test_each_mutant_counts_for_its_module():
    assert module_of("ecu.envelope.xǁOutputEnvelopeǁapply__mutmut_1", MODULES) == "ecu/envelope.py"
    assert module_of("ecu.calibration.checks.x_check_value__mutmut_1", MODULES) == "ecu/calibration/checks.py"
    assert module_of("ecu.envelope_study.x_f__mutmut_1", MODULES) is None     # a prefix is not the module
    assert module_of("ecu.kalman.x_step__mutmut_1", MODULES) is None


def test_killed_and_timed_out_count_everything_else_does_not():
    rows = {row["module"]: row for row in scores(parse_results(RESULTS, MODULES))}
    codec = rows["antishuffle/bus/codec.py"]
    assert (codec["mutants"], codec["killed"], codec["timeouts"]) == (3, 2, 1)
    assert codec["score_pct"] == pytest.approx(200 / 3)
    assert codec["not_killed"] == {"antishuffle.bus.codec.xǁMessageCodecǁdecode__mutmut_2": "survived"}
    assert rows["antishuffle/bus/monitor.py"]["score_pct"] == 0.0
    assert rows["ecu/envelope.py"]["score_pct"] == 100.0
    assert rows["ecu/calibration/checks.py"]["killed"] == 0 and rows["ecu/calibration/checks.py"]["mutants"] == 2
    assert sum(row["mutants"] for row in rows.values()) == 7                  # ecu.kalman is not ours


def test_a_module_without_mutants_has_no_score():
    assert scores(parse_results("", ["ecu/weights.py"]))[0]["score_pct"] is None


def test_the_configured_modules_and_tests_exist():
    config = mutmut_config()
    repo = Path(__file__).resolve().parents[1]
    assert config["only_mutate"] and all((repo / path).is_file() for path in config["only_mutate"])
    assert all((repo / path).is_file() for path in config["pytest_add_cli_args_test_selection"])
