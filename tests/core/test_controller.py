"""AntiShuffleController contract: finite and enveloped outputs for any input, and the safe
ramp to zero when the inputs are invalid or not finite."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings as hyp_settings
from hypothesis import strategies as st

from antishuffle.physics.driveline import quasi_static_state
from ecu.controller import AntiShuffleController, EcuInputs, available_modes
from ecu.envelope import MIN_RAMP_OUT_S, TorqueEnvelope

@pytest.fixture(scope="module")
def slow_settings(settings):
    """The shipped settings: their safe state ramps out over several periods (ramp_out_s)."""
    assert settings.envelope.ramp_out_s >= MIN_RAMP_OUT_S
    return settings


def _cruise_inputs(settings, torque_nm=90.0, speed_m_s=5.0, engine_offset=0.0) -> EcuInputs:
    x = quasi_static_state(speed_m_s, torque_nm, settings.roads["dry"].tyre, settings.params)
    return EcuInputs(x.engine_speed_rad_s + engine_offset, x.wheel_speed_rad_s, x.vehicle_speed_m_s, torque_nm)


def _wound_up(settings, mode="alqt"):
    """A controller commanding a large compensation: the engine runs 8 rad/s ahead of i * wheel
    (a twist rate the feedback damps hard)."""
    ctrl = AntiShuffleController(settings, mode)
    ctrl.step(_cruise_inputs(settings))
    out = None
    for _ in range(12):
        out = ctrl.step(_cruise_inputs(settings, engine_offset=8.0))
    assert out.active and abs(out.compensation_nm) > 30.0, out
    return ctrl, out.compensation_nm


def _assert_safe_ramp(ctrl, start_nm, step_fn, settings):
    step = TorqueEnvelope.of(settings.envelope).ramp_out_rate_nm_s * settings.period_s
    previous = start_nm
    periods = math.ceil(abs(start_nm) / step - 1e-9)
    outs = [step_fn(ctrl) for _ in range(periods + 3)]
    for k, out in enumerate(outs):
        assert not out.active
        assert abs(out.compensation_nm) <= abs(previous) + 1e-12          # toward zero
        assert abs(out.compensation_nm - previous) <= step + 1e-9         # within the rate limit
        previous = out.compensation_nm
    assert outs[periods - 1].compensation_nm == 0.0
    assert abs(outs[periods - 2].compensation_nm) > 0.0                  # a ramp, not a jump
    assert all(o.compensation_nm == 0.0 for o in outs[periods - 1:])


def test_invalid_inputs_ramp_the_compensation_to_zero(slow_settings):
    ctrl, start = _wound_up(slow_settings)
    _assert_safe_ramp(ctrl, start, lambda c: c.step(_cruise_inputs(slow_settings), inputs_valid=False),
                      slow_settings)


def test_missing_inputs_ramp_the_compensation_to_zero(slow_settings):
    """No frame at all this period (``inputs=None``): the same safe ramp."""
    ctrl, start = _wound_up(slow_settings)
    _assert_safe_ramp(ctrl, start, lambda c: c.step(None), slow_settings)


@pytest.mark.parametrize("field", ["engine_speed_rad_s", "wheel_speed_rad_s", "vehicle_speed_m_s",
                                   "demand_torque_nm"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_input_gives_the_safe_ramp(field, bad, slow_settings):
    ctrl, start = _wound_up(slow_settings)
    bad_inputs = dataclasses.replace(_cruise_inputs(slow_settings), **{field: bad})
    _assert_safe_ramp(ctrl, start, lambda c: c.step(bad_inputs), slow_settings)


def test_recovers_after_invalid_inputs(settings):
    ctrl, _ = _wound_up(settings)
    for _ in range(3):
        ctrl.step(_cruise_inputs(settings), inputs_valid=False)
    out = ctrl.step(_cruise_inputs(settings))       # re-initialized from these measurements
    assert out.active and not out.numeric_fault
    assert all(math.isfinite(v) for v in out.estimated_state)
    assert abs(out.compensation_nm) < 5.0           # estimate starts at the measurement: calm


def test_mode_none_never_compensates(settings):
    ctrl = AntiShuffleController(settings, "none")
    for k in range(10):
        out = ctrl.step(_cruise_inputs(settings, engine_offset=8.0 * (k % 2)))
        assert out.compensation_nm == 0.0 and not out.active


def test_unknown_mode_is_rejected(settings):
    assert available_modes(settings) == ["none", "flqt-dry", "flqt-wet", "flqt-cobble", "alqt"]
    with pytest.raises(ValueError, match="unknown controller mode"):
        AntiShuffleController(settings, "lqr")


SPEED = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-5.0, 800.0))
INPUTS = st.builds(EcuInputs, engine_speed_rad_s=SPEED, wheel_speed_rad_s=SPEED,
                   vehicle_speed_m_s=SPEED, demand_torque_nm=SPEED)


# Absurd inputs (a wheel at rest, a negative speed) make the model overflow on the way to the
# non-finite check that resets the estimator; numpy's overflow warnings are expected there.
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@hyp_settings(max_examples=100, deadline=None)
@given(mode=st.sampled_from(["alqt", "flqt-dry", "flqt-cobble"]),
       steps=st.lists(st.tuples(INPUTS, st.booleans()), min_size=1, max_size=15))
def test_outputs_are_finite_and_enveloped_for_any_inputs(settings, mode, steps):
    env = settings.envelope
    ctrl = AntiShuffleController(settings, mode)
    previous = 0.0
    for inputs, valid in [(_cruise_inputs(settings), True), *steps]:
        out = ctrl.step(inputs, inputs_valid=valid)
        assert math.isfinite(out.compensation_nm)
        assert abs(out.compensation_nm) <= env.max_abs_nm
        assert abs(out.compensation_nm - previous) <= env.max_rate_nm_s * settings.period_s + 1e-9
        if out.active:
            assert all(math.isfinite(v) for v in out.estimated_state)
        previous = out.compensation_nm


@pytest.mark.parametrize("backend", ["fast", "reference"])
def test_an_exported_state_is_a_snapshot_that_another_controller_carries_on_from(settings, backend):
    """export_state copies what the controller learnt; a fresh controller given it with
    with_state continues exactly like the original, which itself goes on unaffected."""
    from ecu.controller import resolve_backend

    if backend == "fast" and resolve_backend("auto") != "fast":
        pytest.skip("the fast backend needs numba")
    original = AntiShuffleController(settings, "alqt", backend=backend)
    original.step(_cruise_inputs(settings))
    for k in range(8):
        original.step(_cruise_inputs(settings, engine_offset=float(k)))
    state = original.export_state()
    prior = state.x_prior.copy()
    twin = AntiShuffleController(settings, "alqt", backend=backend).with_state(state)
    for k in range(20):
        inputs = _cruise_inputs(settings, engine_offset=4.0 - 0.5 * k)
        assert original.step(inputs) == twin.step(inputs)
    assert (state.x_prior == prior).all()          # the snapshot did not move with the controllers
    with pytest.raises(ValueError, match="road model"):
        AntiShuffleController(settings, "alqt").with_state(dataclasses.replace(state, road_model_id="snow"))


def _wobbling(settings, k: int) -> EcuInputs:
    """Cruise inputs whose engine runs a little ahead and behind: the controller commands."""
    return _cruise_inputs(settings, engine_offset=6.0 * math.sin(0.7 * k))


@pytest.mark.parametrize("backend", ["reference", "fast"])
def test_the_estimate_follows_the_applied_torque_not_the_command(settings, backend):
    """Estimates from the compensation the engine reports it applied (ActualTorque - demand):
    reported as commanded, they are the estimates of a controller that was not told; reported
    as 0 (never applied), they are those of a controller that commanded nothing (mode none)."""
    told_as_commanded = AntiShuffleController(settings, "alqt", backend=backend)
    not_told = AntiShuffleController(settings, "alqt", backend=backend)
    told_zero = AntiShuffleController(settings, "alqt", backend=backend)
    nothing = AntiShuffleController(settings, "none", backend=backend)
    last = 0.0
    for k in range(40):
        inputs = _wobbling(settings, k)
        a = told_as_commanded.step(dataclasses.replace(inputs, applied_compensation_nm=last))
        b = not_told.step(inputs)
        c = told_zero.step(dataclasses.replace(inputs, applied_compensation_nm=0.0))
        d = nothing.step(inputs)
        last = a.compensation_nm
        assert a.torque_measured and c.torque_measured and not b.torque_measured
        assert a.estimated_state == pytest.approx(b.estimated_state, rel=1e-12, abs=1e-12)
        assert c.estimated_state == pytest.approx(d.estimated_state, rel=1e-9, abs=1e-12)
        assert c.slope_estimate == pytest.approx(d.slope_estimate, rel=1e-9) or math.isnan(d.slope_estimate)
    assert max(abs(told_zero.step(_wobbling(settings, 40)).compensation_nm), abs(last)) > 1.0   # it did command
