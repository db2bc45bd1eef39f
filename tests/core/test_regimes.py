"""Table I classification and the switch with relative hysteresis and dwell (ecu.regimes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecu.regimes import NO_COMPENSATION, Regime, SwitchState, classify, next_regime

DT = 0.02


@pytest.fixture(scope="module")
def regimes(settings):
    return settings.regimes


@pytest.fixture(scope="module")
def switch(settings):
    return settings.switch


def _drive(regimes, switch, start: str, slopes, dt=DT, dwell=None):
    state = SwitchState(active=start)
    active = []
    for slope in slopes:
        state = next_regime(state, slope, dt, regimes, switch.hysteresis,
                            switch.dwell_s if dwell is None else dwell)
        active.append(state.active)
    return active


def test_table_one_is_the_shipped_configuration(regimes):
    assert [(r.name, r.min_slope) for r in regimes] == [("dry", 23.6), ("wet", 6.4), ("cobble", 3.9)]
    dry = regimes[0]
    assert np.array_equal(dry.terminal_weight, np.diag([500.0, 1000.0, 500.0]))
    assert np.array_equal(dry.output_weight, np.diag([25.0, 200.0, 50.0]))
    assert dry.input_weight[0, 0] == 0.008


@pytest.mark.parametrize(("slope", "expected"), [
    (40.0, "dry"), (23.6, "dry"), (23.59, "wet"), (10.0, "wet"), (6.4, "wet"), (6.39, "cobble"),
    (3.9, "cobble"), (3.89, NO_COMPENSATION), (0.5, NO_COMPENSATION), (-2.0, NO_COMPENSATION),
])
def test_classify_by_table_one(slope, expected, regimes):
    assert classify(slope, regimes) == expected


@pytest.mark.parametrize("threshold_regime", ["dry", "wet", "cobble"])
def test_no_chatter_while_the_slope_dithers_inside_the_hysteresis(threshold_regime, regimes, switch):
    """A slope alternating across a threshold by up to 90 % of the hysteresis band, every
    period and for far longer than the dwell, never changes the active regime -- from
    either side of the threshold."""
    index = [r.name for r in regimes].index(threshold_regime)
    threshold = regimes[index].min_slope
    below = regimes[index + 1].name if index + 1 < len(regimes) else NO_COMPENSATION
    amplitude = 0.9 * switch.hysteresis * threshold
    rng = np.random.default_rng(index)
    slopes = threshold + amplitude * np.where(np.arange(500) % 2 == 0, 1.0, -1.0) * rng.uniform(0.2, 1.0, 500)
    for start in (threshold_regime, below):
        assert set(_drive(regimes, switch, start, slopes)) == {start}
    # a slow dither (several dwell times on each side) does not switch either
    slow = threshold + amplitude * np.sign(np.sin(np.arange(500) * DT * 2 * math.pi / 0.5))
    for start in (threshold_regime, below):
        assert set(_drive(regimes, switch, start, slow)) == {start}
    # the same slow dither at twice the hysteresis does switch, back and forth
    wide = threshold + 2.0 * switch.hysteresis * threshold * np.sign(np.sin(np.arange(500) * DT * 2 * math.pi / 0.5))
    active = _drive(regimes, switch, threshold_regime, wide)
    assert sum(a != b for a, b in zip(active, active[1:])) >= 10


def test_switches_after_the_dwell_when_clearly_across(regimes, switch):
    dwell_periods = math.ceil(switch.dwell_s / DT - 1e-9)      # 3 periods for 60 ms
    active = _drive(regimes, switch, "wet", [30.0] * 10)
    assert active[:dwell_periods - 1] == ["wet"] * (dwell_periods - 1)
    assert active[dwell_periods - 1:] == ["dry"] * (10 - dwell_periods + 1)


def test_dwell_counts_whole_periods(regimes, switch):
    """The switch happens at the first period at which the candidate has been held for the
    dwell time; a dwell of k periods takes exactly k periods, for every k up to 2 s (the sum
    of k periods of 0.02 s falls short of k * 0.02 by round-off for some k, e.g. k = 10)."""
    for periods in range(1, 101):
        for dwell_s in (periods * DT, round(periods * DT, 2)):
            active = _drive(regimes, switch, "wet", [30.0] * (periods + 2), dwell=dwell_s)
            assert active.index("dry") == periods - 1, f"dwell {dwell_s} s"
    assert _drive(regimes, switch, "wet", [30.0], dwell=0.0) == ["dry"]
    # a dwell between two periods rounds up: 0.05 s takes 3 periods
    assert _drive(regimes, switch, "wet", [30.0] * 4, dwell=0.05).index("dry") == 2


def test_interrupted_candidate_restarts_its_dwell(regimes, switch):
    """Back inside the active band before the dwell: the candidate is dropped."""
    slopes = [30.0, 30.0, 15.0, 30.0, 30.0, 30.0]
    active = _drive(regimes, switch, "wet", slopes)
    assert active == ["wet", "wet", "wet", "wet", "wet", "dry"]


def test_below_the_lowest_band_means_no_compensation(regimes, switch):
    active = _drive(regimes, switch, "cobble", [2.0] * 5)
    assert active[-1] == NO_COMPENSATION
    # and back up once clearly above 3.9 * (1 + hysteresis)
    active = _drive(regimes, switch, NO_COMPENSATION, [3.9 * (1 + switch.hysteresis) * 1.01] * 5)
    assert active[-1] == "cobble"


def test_a_large_drop_goes_straight_to_the_band_it_lands_in(regimes, switch):
    active = _drive(regimes, switch, "dry", [5.0] * 5)
    assert "wet" not in active and active[-1] == "cobble"


def _two_bands():
    weight = np.eye(3)
    return (Regime("high", "dry", 40.0, weight, weight, np.eye(1)), Regime("low", "wet", 20.0, weight, weight, np.eye(1)))


def test_the_hysteresis_band_holds_its_lower_edge_not_its_upper():
    """With 25 % hysteresis "low" (20..40) is kept from 15 up to, not including, 50."""
    bands = _two_bands()
    low = SwitchState(active="low")
    assert next_regime(low, 15.0, DT, bands, 0.25, 0.0).active == "low"
    assert next_regime(low, 14.999, DT, bands, 0.25, 0.0).active == NO_COMPENSATION
    assert next_regime(low, 49.999, DT, bands, 0.25, 0.0).active == "low"
    assert next_regime(low, 50.0, DT, bands, 0.25, 0.0).active == "high"


def test_a_new_candidate_starts_its_dwell_from_zero():
    bands = _two_bands()
    state = next_regime(SwitchState(active="low"), 60.0, DT, bands, 0.0, 0.05)      # "high" for 20 ms
    assert (state.active, state.candidate) == ("low", "high")
    state = next_regime(state, 1.0, DT, bands, 0.0, 0.05)                           # then "none": 20 ms, not 40
    assert (state.active, state.candidate, state.candidate_for_s) == ("low", NO_COMPENSATION, DT)
    state = next_regime(state, 1.0, DT, bands, 0.0, 0.05)
    assert state.active == "low" and state.candidate_for_s == pytest.approx(2 * DT)


def test_the_dwell_allows_for_the_round_off_of_its_sum():
    """A candidate held for dwell_s less 1 ns takes over; 2 ns less does not."""
    bands = _two_bands()
    for held_s, active in [(0.5 - 1e-9, "high"), (0.5 - 2e-9, "low")]:
        assert next_regime(SwitchState(active="low"), 60.0, held_s, bands, 0.0, 0.5).active == active
