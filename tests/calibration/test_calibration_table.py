"""The parameter table, validation, the settings built from a calibration, TOML and diff."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.config.loader import validate_model
from antishuffle.config.toml_writer import dumps_toml
from ecu.calibration.checks import CalibrationError
from ecu.calibration.documents import relocate_document
from ecu.calibration.exchange import CalibrationExchange
from ecu.calibration.parameter_set import CalibrationSet
from ecu.calibration.table import diff_documents
from ecu.config import EcuConfig, load_ecu_settings, settings_from_config
from ecu.controller import AntiShuffleController, EcuInputs, resolve_backend

REQUIRED = [
    "regimes/dry/F", "regimes/dry/Q", "regimes/dry/R", "regimes/wet/F", "regimes/wet/Q", "regimes/wet/R",
    "regimes/cobble/R", "regimes/wet/min_slope", "switch/hysteresis", "switch/dwell_s",
    "controller/horizon_steps", "rls/forgetting", "kalman/measurement_sigma/engine_speed_rad_s",
    "kalman/process_sigma/shaft_twist_rad", "envelope/max_abs_nm", "envelope/max_rate_nm_s",
]


def assert_settings_equal(a, b) -> None:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "regimes":
            assert [r.name for r in x] == [r.name for r in y]
            for rx, ry in zip(x, y):
                assert rx.min_slope == ry.min_slope and rx.road_model == ry.road_model
                for w in ("terminal_weight", "output_weight", "input_weight"):
                    assert np.array_equal(getattr(rx, w), getattr(ry, w)), (rx.name, w)
        elif isinstance(x, np.ndarray):
            assert np.array_equal(x, y), f.name
        else:
            assert x == y, f.name


def test_table_has_every_parameter_the_issue_names_with_units(initial):
    params = initial.parameters
    assert set(REQUIRED) <= set(params)
    for p in params.values():
        assert p.unit and p.description and p.low <= p.high, p.key
    assert params["regimes/wet/R"].unit == "1/(N m)^2"
    assert params["envelope/max_rate_nm_s"].unit == "N m/s"
    assert initial.value("regimes/wet/R") == 0.04
    assert initial.value("regimes/wet/Q") == [10.0, 100.0, 200.0]
    described = params["regimes/wet/R"].describe(0.04)
    assert described["value"] == 0.04 and described["limits"] == [1e-6, 1e3]


def test_settings_built_from_the_document_equal_what_the_ecu_loads(settings, initial):
    cfg = validate_model(EcuConfig, dict(initial.document), settings.source)
    assert_settings_equal(settings_from_config(cfg, settings), settings)


def test_a_valid_change_changes_that_weight_only(initial):
    new, changes = initial.with_changes({"regimes/wet/R": 0.4})
    assert [(c.key, c.old, c.new) for c in changes] == [("regimes/wet/R", 0.04, 0.4)]
    assert new.settings.regime("wet").input_weight[0, 0] == 0.4
    assert initial.settings.regime("wet").input_weight[0, 0] == 0.04          # the old set is untouched
    assert initial.value("regimes/wet/R") == 0.04
    assert new.settings.regime("dry").input_weight[0, 0] == 0.008
    full, _ = initial.with_changes({"regimes/wet/Q": [[10, 1, 0], [1, 100, 0], [0, 0, 200]]})
    assert full.settings.regime("wet").output_weight[0, 1] == 1.0


def test_kalman_sigmas_become_covariances_and_thresholds_move_within_their_order(initial):
    new, _ = initial.with_changes({"kalman/measurement_sigma/engine_speed_rad_s": 0.5,
                                   "regimes/cobble/min_slope": 5.0, "regimes/wet/min_slope": 20.0})
    assert new.settings.measurement_cov[0, 0] == pytest.approx(0.25)
    assert [(r.name, r.min_slope) for r in new.settings.regimes] == [("dry", 23.6), ("wet", 20.0), ("cobble", 5.0)]


@pytest.mark.parametrize("changes, misplaced", [
    ({"regimes/dry/min_slope": 0.1}, "'dry'"),          # dry weights below the cobble band (issue 12)
    ({"regimes/cobble/min_slope": 30.0}, "'dry'"),      # cobble above dry: dry now sits below it
    ({"regimes/wet/min_slope": 3.0}, "'wet'"),
])
def test_thresholds_keep_the_order_of_their_road_models(initial, changes, misplaced):
    with pytest.raises(CalibrationError, match="keep the order of their road models") as info:
        initial.with_changes(changes)
    assert misplaced in str(info.value)


def test_same_values_are_no_change(initial):
    same, changes = initial.with_changes({"regimes/wet/R": 0.04, "regimes/wet/Q": [10, 100, 200]})
    assert changes == () and same is initial


@pytest.mark.parametrize("changes, reason", [
    ({"regimes/wet/R": -1.0}, "outside the calibration limits"),
    ({"regimes/wet/R": 0.0}, "outside the calibration limits"),
    ({"regimes/wet/R": "0.4"}, "must be a number"),
    ({"regimes/wet/R": True}, "must be a number"),
    ({"regimes/wet/R": math.nan}, "must be finite"),
    ({"regimes/wet/R": [0.4]}, "must be a number"),
    ({"regimes/wet/Q": [[1, 2, 0], [2, 1, 0], [0, 0, 1]]}, "positive semidefinite"),
    ({"regimes/wet/F": [-1.0, 1.0, 1.0]}, "positive semidefinite"),
    ({"regimes/wet/Q": [[1, 1, 0], [0, 1, 0], [0, 0, 1]]}, "symmetric"),
    ({"regimes/wet/Q": [1.0, 2.0]}, "a diagonal [a, b, c] or a 3x3 matrix"),
    ({"regimes/wet/Q": [1.0, 2.0, 1e9]}, "calibration limit"),
    ({"controller/horizon_steps": 0}, "outside the calibration limits"),
    ({"controller/horizon_steps": 500}, "outside the calibration limits"),
    ({"controller/horizon_steps": 25.0}, "must be an integer"),
    ({"rls/forgetting": 1.5}, "outside the calibration limits"),
    ({"rls/slope_bounds": [5.0, 1.0]}, "low < high"),
    ({"rls/max_covariance": 10.0}, "max_covariance must be at least initial_covariance"),
    ({"regimes/wet/min_slope": 23.6}, "thresholds must be distinct"),
    ({"switch/hysteresis": 0.5}, "outside the calibration limits"),
    ({"regimes/ice/R": 1.0}, "not a calibratable parameter"),
    ({"controller/period_s": 0.01}, "not a calibratable parameter"),
    ({}, "at least one parameter"),
    ({"regimes/wet/R": 0.4, "regimes/dry/R": -1.0}, "regimes/dry/R"),  # one bad value rejects the write
    ({"regimes/wet/R": 10 ** 400}, "must be finite"),     # a 401-digit JSON integer (issue 12: OverflowError)
    ({"controller/horizon_steps": 10 ** 400}, "outside the calibration limits"),
    ({"regimes/wet/F": [10 ** 400, 1.0, 1.0]}, "must be finite"),
])
def test_invalid_values_are_rejected_with_the_reason(initial, changes, reason):
    with pytest.raises(CalibrationError) as info:
        initial.with_changes(changes)
    assert reason in str(info.value)
    assert initial.value("regimes/wet/R") == 0.04


def test_exchange_refuses_writes_when_disabled(initial):
    exchange = CalibrationExchange(initial, writes_enabled=False)
    with pytest.raises(CalibrationError, match="writes are disabled"):
        exchange.submit({"regimes/wet/R": 0.4}, source="t", request_id="1")
    assert exchange.take_update() is None and exchange.latest is initial


def test_exchange_hands_everything_staged_over_once(initial):
    records = []
    exchange = CalibrationExchange(initial, writes_enabled=True, on_applied=records.append)
    exchange.submit({"regimes/wet/R": 0.4}, source="a", request_id="1")
    exchange.submit({"regimes/wet/R": 0.5, "switch/dwell_s": 0.1}, source="b", request_id="2")
    assert exchange.running is initial                     # nothing runs before the control task takes it
    update = exchange.take_update()
    assert exchange.take_update() is None
    assert update.settings.regime("wet").input_weight[0, 0] == 0.5 and update.settings.switch.dwell_s == 0.1
    assert [c.old for c in update.requests[1].changes] == [0.4, 0.06]   # validated on top of the first
    exchange.applied(update, cycle=7, t_s=0.14)
    assert exchange.running is update.calibration
    assert [(r.request.request_id, r.cycle, r.change_count) for r in records] == [("1", 7, 1), ("2", 7, 3)]
    assert exchange.change_count == 3


@pytest.fixture(scope="module")
def bus_inputs(settings, wet_scenario) -> list[EcuInputs]:
    """What the ECU sees every 20 ms during a tip-in on wet asphalt (offline closed loop)."""
    trace = run_closed_loop(wet_scenario, settings, "alqt", seed=3)
    every = round(settings.period_s / (trace.t_s[1] - trace.t_s[0]))
    return [EcuInputs(engine_speed_rad_s=float(trace.engine_speed_rad_s[k]),
                      wheel_speed_rad_s=float(trace.wheel_speed_rad_s[k]),
                      vehicle_speed_m_s=float(trace.vehicle_speed_m_s[k]),
                      demand_torque_nm=float(trace.demand_torque_nm[k]))
            for k in range(0, len(trace.t_s), every)]


@pytest.mark.parametrize("mode", ["alqt", "flqt-wet"])
@pytest.mark.parametrize("backend", ["fast", "reference"])
def test_recalibrated_controller_matches_a_fresh_one(initial, bus_inputs, mode, backend):
    """A controller that ran on the old settings, recalibrated and reset, computes exactly
    what a new one built on the new settings does: nothing derived from the old settings
    (weights, limits, covariances, cached or packed copies of them) survives."""
    if backend == "fast" and resolve_backend("auto") != "fast":
        pytest.skip("the fast backend needs numba")
    new, _ = initial.with_changes({"regimes/wet/R": 0.4, "regimes/wet/F": [50.0, 200.0, 2000.0],
                                   "controller/horizon_steps": 30, "envelope/max_abs_nm": 5.0,
                                   "kalman/process_sigma/engine_speed_rad_s": 0.7, "rls/forgetting": 0.9})
    used = AntiShuffleController(initial.settings, mode, backend=backend)
    for inputs in bus_inputs[:60]:
        used.step(inputs)
    used = used.recalibrated(new.settings)
    used.reset()
    fresh = AntiShuffleController(new.settings, mode, backend=backend)
    old = AntiShuffleController(initial.settings, mode, backend=backend)
    a = [used.step(i).compensation_nm for i in bus_inputs]
    b = [fresh.step(i).compensation_nm for i in bus_inputs]
    c = [old.step(i).compensation_nm for i in bus_inputs]
    assert a == b
    assert max(abs(x - y) for x, y in zip(a, c)) > 1.0     # the change matters
    assert max(abs(v) for v in a) == 5.0                   # the new envelope bounds it


@pytest.mark.parametrize("backend", ["fast", "reference"])
def test_recalibrating_to_the_same_settings_changes_nothing(initial, bus_inputs, backend):
    """The state a running controller carries (estimate, covariance, RLS, switch, reference,
    last command) moves over whole: swapping in equal settings mid-run is invisible."""
    if backend == "fast" and resolve_backend("auto") != "fast":
        pytest.skip("the fast backend needs numba")
    steady = AntiShuffleController(initial.settings, "alqt", backend=backend)
    swapped = AntiShuffleController(initial.settings, "alqt", backend=backend)
    a, b = [], []
    for k, inputs in enumerate(bus_inputs):
        if k in (30, 61, 62, 100):
            swapped = swapped.recalibrated(initial.settings)
        a.append(steady.step(inputs))
        b.append(swapped.step(inputs))
    assert a == b
    assert max(abs(o.compensation_nm) for o in a) > 5.0


def test_dumped_document_reads_back_and_loads_as_the_same_settings(settings, initial, tmp_path):
    new, _ = initial.with_changes({"regimes/wet/R": 0.4, "regimes/dry/Q": [[25, 1, 0], [1, 200, 0], [0, 0, 50]]})
    text = dumps_toml(new.document, "saved by a test\nsecond line")
    assert text.startswith("# saved by a test\n# second line\n")
    assert tomllib.loads(text) == new.document
    target = tmp_path / "elsewhere" / "my-wet.toml"
    target.parent.mkdir()
    target.write_text(dumps_toml(relocate_document(new.document, settings.source, target)))
    assert_settings_equal(dataclasses.replace(load_ecu_settings(target), source=settings.source), new.settings)


def test_diff_lists_calibratable_and_other_differences(initial):
    new, _ = initial.with_changes({"regimes/wet/R": 0.4, "controller/horizon_steps": 30})
    other = {**new.document, "reference": {**new.document["reference"], "substeps": 3}}
    changes, others = diff_documents(initial.document, other)
    assert [(c.key, c.old, c.new) for c in changes] == [("controller/horizon_steps", 25, 30),
                                                         ("regimes/wet/R", 0.04, 0.4)]
    assert others == ["reference.substeps"]
    assert diff_documents(initial.document, {**initial.document,
                                             "regimes": [{**r, "Q": np.diag(r["Q"]).tolist()}
                                                         for r in initial.document["regimes"]]}) == ([], [])


def test_limits_are_only_ever_tightened_online(initial):
    """The envelope may come down while the car drives, never go above the start-up file's
    values (issue 12: 150 Nm and 10 000 Nm/s were accepted)."""
    start = initial.settings.envelope
    for key, at_start, issue_value in (("envelope/max_abs_nm", start.max_abs_nm, 150.0),
                                       ("envelope/max_rate_nm_s", start.max_rate_nm_s, 10000.0)):
        assert initial.parameters[key].high == at_start
        for above in (at_start * 1.0001, at_start + 1.0, issue_value):
            with pytest.raises(CalibrationError, match="outside the calibration limits"):
                initial.with_changes({key: above})
        lower, _ = initial.with_changes({key: at_start / 2})
        assert lower.value(key) == at_start / 2
        # once lowered, the way back up ends at the start-up value, not at the lowered one
        back, _ = lower.with_changes({key: at_start})
        assert back.value(key) == at_start
        with pytest.raises(CalibrationError, match="outside the calibration limits"):
            lower.with_changes({key: at_start + 1.0})


def test_any_exception_while_validating_is_a_rejection(initial, monkeypatch):
    """Whatever a value does to the checks, the write is refused with the reason, never lost."""
    exchange = CalibrationExchange(initial, writes_enabled=True)

    def explode(*_args, **_kwargs):
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr(CalibrationSet, "with_changes", explode)
    with pytest.raises(CalibrationError, match="could not be validated .RecursionError: maximum recursion"):
        exchange.submit({"regimes/wet/R": 0.4}, source="t", request_id="1")
    assert exchange.take_update() is None and exchange.latest is initial


def test_a_reason_names_the_type_and_value_it_got_and_stays_short(initial):
    with pytest.raises(CalibrationError) as info:
        initial.with_changes({"regimes/wet/R": "0.4"})
    assert str(info.value) == "regimes/wet/R: must be a number, got str '0.4'"
    with pytest.raises(CalibrationError) as info:
        initial.with_changes({"regimes/wet/Q": ["a" * 100] * 6})
    got = str(info.value).partition(", got ")[2]
    assert got.startswith("list ['aaaa") and len(got) == 80          # the value's description is cut at 80


def test_an_error_names_the_key_and_the_reason_apart():
    error = CalibrationError("regimes/wet/R", "must be a number")
    assert (error.key, error.reason, str(error)) == ("regimes/wet/R", "must be a number", "regimes/wet/R: must be a number")
    whole = CalibrationError("", "a write needs at least one parameter")
    assert str(whole) == "a write needs at least one parameter"              # no key: no prefix
