"""The tuner's search space and its scoring, without running a tune: the base point is the
base configuration, every point is a complete configuration that loads, the threshold
ranges come from the tyre curves; ratios against no control, the `change` class and the
constraints on hand-made results."""

from __future__ import annotations

import numpy as np
import optuna
import pytest

from antishuffle.apps import scoring
from antishuffle.apps.engine import COMMAND_BINS, JobResult
from antishuffle.apps.tune_space import SearchSpace, slope_band
from antishuffle.config.loader import read_toml
from antishuffle.errors import ConfigError
from antishuffle.resources import config_file
from ecu.config import load_ecu_settings


@pytest.fixture(scope="module")
def space():
    return SearchSpace(config_file("ecu.toml"))


def test_the_base_point_is_table_i(space, settings):
    point = space.base_point()
    assert set(point) == {p.name for p in space.params}       # every parameter, inside its range
    data = space.config_data(point)
    base = read_toml(config_file("ecu.toml"))
    # the same file but for the mass estimate, which a tuned set always has
    assert data.pop("mass_estimator")["enabled"] is True
    assert data["regimes"] == sorted(base.pop("regimes"), key=lambda e: -e["min_slope"])
    data.pop("regimes")
    data["switch"].pop("tangent_model")
    assert data == base
    tuned = space.settings(point)
    assert [r.name for r in tuned.regimes] == [r.name for r in settings.regimes]
    assert all(np.array_equal(a.output_weight, b.output_weight) for a, b in zip(tuned.regimes, settings.regimes))


def test_threshold_ranges_lie_around_the_gaps_between_the_roads(space, settings):
    bands = {road_id: slope_band(road.tyre) for road_id, road in settings.roads.items()}
    dry, wet = space.param("dry.min_slope"), space.param("wet.min_slope")
    assert dry.low < bands["wet"][1] < bands["dry"][0] < dry.high       # wet tops 17.0, dry starts 25.9
    assert wet.low < bands["cobble"][1] < bands["wet"][0] < wet.high
    assert dry.low > wet.high                                          # the order of the sets cannot flip


def test_any_point_is_a_complete_configuration_that_loads(space, tmp_path):
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    valid = 0
    for _ in range(12):
        trial = study.ask()
        point = space.suggest(trial)
        try:
            settings = space.settings(point)
        except ConfigError as exc:
            # the one way a point can be invalid: road models out of the thresholds' order
            assert "keep the order of their road models" in exc.reason
            study.tell(trial, 0.0)
            continue
        path = space.write(point, tmp_path / f"t{trial.number}.toml", "a test point")
        loaded = load_ecu_settings(path)
        assert loaded.mass_estimator.enabled and settings.mass_estimator.enabled
        assert {r.name for r in loaded.regimes} == {"dry", "wet", "cobble"}
        valid += 1
        study.tell(trial, 0.0)
    assert valid >= 2


def _result(segments, windows, roads=None, comp=1.0):
    return JobResult(scenario="s", controller="alqt", seed=1, settings_key="k", simulated_s=1.0,
                     segments=segments, segment_roads=roads or {k: k.split("-")[0] for k in segments},
                     window_roads=windows, changes=[], switch_ok=1.0, compensation_rms_nm=comp,
                     command_abs_counts=np.zeros(COMMAND_BINS, dtype=int),
                     command_step_counts=np.zeros(COMMAND_BINS, dtype=int))


def _metrics(x):
    return {name: x for name in scoring.MEANS} | {"switch_ok": 1.0, "speed_err_rms": 0.01}


def test_ratios_classes_and_constraints():
    none = [_result({"dry": _metrics(1.0), "wet": _metrics(2.0)}, {"dry": ("dry",), "wet": ("wet", "dry")})]
    alqt = [_result({"dry": _metrics(0.4), "wet": _metrics(1.0)}, {"dry": ("dry",), "wet": ("wet", "dry")})]
    figs = scoring.figures(alqt, none)
    assert set(figs) == {"dry", "wet", scoring.CHANGE}   # wet's window saw a change: class "change"
    assert figs["dry"].ratios["shuffle_vs_rigid_rms"] == pytest.approx(0.4)
    assert figs[scoring.CHANGE].ratios["overshoot"] == pytest.approx(0.5)
    assert figs["wet"].segments == 0 and figs["wet"].means["switch_ok"] == 1.0   # switch_ok still counts
    assert scoring.objectives(figs, 3.0) == (pytest.approx(0.45), 3.0)
    cons = scoring.constraints(figs)
    assert cons["speed"] == pytest.approx(0.01 - 0.05) and cons["switch"] == pytest.approx(-0.05)
    assert cons["no_worse"] == pytest.approx(0.4 - 1.05)
    assert scoring.penalized(0.45, cons) == pytest.approx(0.45)
    assert scoring.penalized(0.45, {**cons, "speed": 0.01}) == pytest.approx(0.45 + 20.0 * 0.01)
    # the same runs against themselves: every ratio 1
    assert all(v == pytest.approx(1.0) for f in scoring.figures(none, none).values() for v in f.ratios.values()
               if v is not None)


def test_the_batch_table_keeps_its_columns_when_a_figure_is_missing():
    """A mean that is none (a road whose window the run never reached; a negative demand
    with no tip-in) is '-' in its column's width: it was a bare '-' that shifted every
    column after it to the left."""
    from antishuffle.apps.comparison import format_comparison

    def figures(value):
        names = ("shuffle_vs_rigid_rms", "residual_vs_rigid_rms", "overshoot", "speed_err_rms", "switch_ok")
        return {"means": dict.fromkeys(names, value), "ratios_vs_none": dict.fromkeys(scoring.DAMPING, value)}

    result = {"runs": 2, "workers": 1, "simulated_s": 20.0, "wall_s": 1.0, "sim_s_per_s": 20.0, "seeds": 1,
              "suites": {"one": {"scenarios": 1, "configs": {"config/ecu": {"modes": {"none": {"figures": {
                  "dry": figures(0.5), "wet": figures(None)}}}}}}}}
    header, known, missing = format_comparison(result).splitlines()[2:5]
    table = "\n".join((header, known, missing))
    for name in ("shuffle_vs_rigid", "residual_vs_rigid", "overshoot", "speed_err", "switch_ok"):
        end = header.index(name) + len(name)          # the numbers are right-aligned under their names
        assert known[end - 1] == "0" and known[end] == " " and missing[end - 1:end + 1] == "- ", (name, table)
    assert known.index("  0.50/") == missing.index("  -/") == header.index("  ratios vs none"), table
