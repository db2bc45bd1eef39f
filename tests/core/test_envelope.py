"""The output envelope: no request, however wild, gets past the absolute and rate limits."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings as hyp_settings
from hypothesis import strategies as st

from ecu.envelope import TorqueEnvelope

ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
LIMITS = st.tuples(st.floats(0.1, 500.0), st.floats(1.0, 1e5), st.floats(1e-3, 0.1))


def _tolerance(x: float) -> float:
    return 1e-12 * max(1.0, abs(x))


@hyp_settings(max_examples=300, deadline=None)
@given(limits=LIMITS, requests=st.lists(ANY_FLOAT, min_size=1, max_size=40))
def test_sequence_never_leaves_the_envelope(limits, requests):
    max_abs, max_rate, dt = limits
    envelope = TorqueEnvelope(max_abs_nm=max_abs, max_rate_nm_s=max_rate)
    previous = 0.0
    for request in requests:
        out = envelope.limit(request, previous, dt)
        assert math.isfinite(out)
        assert abs(out) <= max_abs + _tolerance(max_abs)
        assert abs(out - previous) <= max_rate * dt + _tolerance(max_abs)
        previous = out


@hyp_settings(max_examples=300, deadline=None)
@given(limits=LIMITS, request=ANY_FLOAT, start=st.floats(-1.0, 1.0))
def test_single_request_from_anywhere_inside(limits, request, start):
    max_abs, max_rate, dt = limits
    envelope = TorqueEnvelope(max_abs, max_rate)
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
    envelope = TorqueEnvelope(env.max_abs_nm, env.max_rate_nm_s)
    step = env.max_rate_nm_s * 0.005
    out = envelope.limit(bad, env.max_abs_nm, 0.005)
    assert out == pytest.approx(env.max_abs_nm - step)
    assert envelope.limit(bad, 0.5 * step, 0.005) == 0.0
