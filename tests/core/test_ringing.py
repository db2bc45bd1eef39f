"""The ringing figures (frequency, damping ratio by log decrement) on signals whose answer
is known in closed form, and on the uncontrolled paper run (plant-spec: ~2.8 Hz, ~0.12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import compute_metrics, ringing


@pytest.mark.parametrize("zeta, f_n", [(0.05, 2.8), (0.12, 2.8), (0.3, 5.0)])
def test_a_damped_sine_gives_its_damped_frequency_and_damping_ratio(zeta, f_n):
    t = np.arange(0.0, 1.8, 0.0005)
    w_n = 2 * math.pi * f_n
    w_d = w_n * math.sqrt(1 - zeta ** 2)
    x = np.exp(-zeta * w_n * t) * np.sin(w_d * t)
    f, z = ringing(t, x)
    # successive peaks of e^(-zeta w_n t) sin(w_d t) are one damped period apart and
    # shrink by exp(-2 pi zeta / sqrt(1 - zeta^2)): the log decrement gives zeta exactly
    assert f == pytest.approx(w_d / (2 * math.pi), rel=1e-3)
    assert z == pytest.approx(zeta, rel=1e-3)


def test_no_second_peak_above_one_percent_is_no_ringing():
    t = np.arange(0.0, 1.8, 0.0005)
    x = np.exp(-60 * t) * np.sin(2 * math.pi * 2.8 * t)     # second peak ~1e-9 of the first
    f, z = ringing(t, x)
    assert math.isnan(f) and math.isnan(z)
    assert all(math.isnan(v) for v in ringing(t, -np.abs(x)))   # nothing positive


def test_the_uncontrolled_dry_tip_in_rings_as_plant_spec_says(settings, scenario):
    uncontrolled = compute_metrics(run_closed_loop(scenario, settings, "none"), settings.regimes)
    dry = uncontrolled["dry"]
    assert 2.6 <= dry["ring_frequency_hz"] <= 3.0        # plant-spec: about 2.8 Hz
    assert 0.08 <= dry["damping_ratio"] <= 0.16          # plant-spec: near 0.12
    assert uncontrolled["wet"]["ring_frequency_hz"] is None   # damped before a second peak (JSON null)
