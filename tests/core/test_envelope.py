"""The output envelope: no request, however wild, gets past the absolute and rate limits; the
safe state ramps out over at least 100 ms from full scale, cycle by cycle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings as hyp_settings
from hypothesis import strategies as st

from ecu.envelope import MIN_RAMP_OUT_S, OutputEnvelope, TorqueEnvelope

ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
LIMITS = st.tuples(st.floats(0.1, 500.0), st.floats(1.0, 1e5), st.floats(1e-3, 0.1), st.floats(MIN_RAMP_OUT_S, 1.0))


def _tolerance(x: float) -> float:
    return 1e-12 * max(1.0, abs(x))


@hyp_settings(max_examples=300, deadline=None)
@given(limits=LIMITS, requests=st.lists(st.tuples(ANY_FLOAT, st.booleans()), min_size=1, max_size=40))
def test_sequence_never_leaves_the_envelope(limits, requests):
    max_abs, max_rate, dt, ramp_out_s = limits
    envelope = TorqueEnvelope(max_abs_nm=max_abs, max_rate_nm_s=max_rate, ramp_out_s=ramp_out_s)
    previous = 0.0
    for request, ramping_out in requests:
        out = envelope.limit(request, previous, dt, ramping_out=ramping_out)
        assert math.isfinite(out)
        assert abs(out) <= max_abs + _tolerance(max_abs)
        rate = min(max_rate, max_abs / ramp_out_s) if ramping_out else max_rate
        assert abs(out - previous) <= rate * dt + _tolerance(max_abs)
        previous = out


@hyp_settings(max_examples=300, deadline=None)
@given(limits=LIMITS, request=ANY_FLOAT, start=st.floats(-1.0, 1.0))
def test_single_request_from_anywhere_inside(limits, request, start):
    max_abs, max_rate, dt, ramp_out_s = limits
    envelope = TorqueEnvelope(max_abs, max_rate, ramp_out_s)
    previous = start * max_abs
    out = envelope.limit(request, previous, dt)
    assert abs(out) <= max_abs + _tolerance(max_abs)
    assert abs(out - previous) <= max_rate * dt + _tolerance(max_abs)
    step = max_rate * dt
    # "inside" as floats see the window [previous - step, previous + step]: a request that is
    # inside only before rounding (|request - previous| == step in floats) is not.
    if math.isfinite(request) and abs(request) <= max_abs and previous - step <= request <= previous + step:
        assert out == request                  # inside the envelope: passed unchanged


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_request_ramps_toward_zero(bad, settings):
    env = settings.envelope
    envelope = TorqueEnvelope.of(env)
    step = env.max_rate_nm_s * 0.005
    out = envelope.limit(bad, env.max_abs_nm, 0.005)
    assert out == pytest.approx(env.max_abs_nm - step)
    assert envelope.limit(bad, 0.5 * step, 0.005) == 0.0


def test_the_safe_state_ramps_out_cycle_by_cycle_from_full_scale(settings):
    """From full scale, every frame of the ramp-out comes down by the same step (the last one
    by what is left), and reaching 0 takes at least 100 ms (issue 12: one 20 ms cycle)."""
    envelope = TorqueEnvelope.of(settings.envelope)
    dt = settings.period_s
    for sign in (1.0, -1.0):
        output = OutputEnvelope(envelope, dt)
        while abs(output.sent_nm) < envelope.max_abs_nm:     # up to full scale at the normal rate
            output.apply(sign * 1e3, ramping_out=False)
        assert output.sent_nm == sign * envelope.max_abs_nm
        step = envelope.ramp_out_rate_nm_s * dt
        expected_cycles = output.cycles_to_zero()
        frames = [output.sent_nm]
        while output.sent_nm != 0.0:
            frames.append(output.apply(0.0, ramping_out=True))
            assert len(frames) < 1000
        drops = -sign * np.diff(frames)
        assert np.all(drops > 0.0) and np.all(drops <= step + 1e-9)
        assert np.allclose(drops[:-1], step)                 # a straight ramp, no step at its end
        assert (len(frames) - 1) * dt >= MIN_RAMP_OUT_S - 1e-9
        assert len(frames) - 1 == expected_cycles and output.cycles_to_zero() == 0
    assert envelope.max_abs_nm / envelope.ramp_out_rate_nm_s >= MIN_RAMP_OUT_S  # the configured time


def test_the_ramp_out_is_never_faster_than_the_rate_limit():
    envelope = TorqueEnvelope(max_abs_nm=40.0, max_rate_nm_s=100.0, ramp_out_s=0.1)   # 400 Nm/s asked
    assert envelope.ramp_out_rate_nm_s == 100.0
    assert envelope.limit(0.0, 40.0, 0.02, ramping_out=True) == pytest.approx(38.0)


def test_a_tightened_limit_is_reached_at_the_rate_limit_not_in_one_step():
    """max_abs lowered online below the torque being sent: it comes down at the rate limit."""
    output = OutputEnvelope(TorqueEnvelope(45.0, 2500.0, 0.15), 0.02)
    output.sent_nm = 45.0
    output.envelope = TorqueEnvelope(5.0, 100.0, 0.15)
    assert output.apply(45.0, ramping_out=False) == pytest.approx(43.0)


def test_the_output_starts_at_zero_nm():
    """The receivers assume 0 Nm before the ECU's first frame: the first frame is at most one
    rate step from 0, and there is nothing to ramp out."""
    output = OutputEnvelope(TorqueEnvelope(50.0, 1000.0, 0.25), 0.02)
    assert output.sent_nm == 0.0 and output.cycles_to_zero() == 0
    assert output.apply(45.0, ramping_out=False) == pytest.approx(20.0, abs=1e-12)   # 1000 Nm/s x 20 ms
    output = OutputEnvelope(TorqueEnvelope(50.0, 1000.0, 0.25), 0.02)
    assert output.apply(-45.0, ramping_out=False) == pytest.approx(-20.0, abs=1e-12)
