"""The timing figures on synthetic timestamps whose answers are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antishuffle.timing.analysis import (
    counter_jumps,
    deviations_ms,
    find_gaps,
    latency_stats,
    match_responses,
    period_stats,
)


def test_a_perfect_schedule_has_the_cycle_as_every_period():
    t = 5.0 + 0.02 * np.arange(101)
    s = period_stats(t, 20.0)
    assert s.count == 101
    assert s.mean_period_ms == pytest.approx(20.0, abs=1e-9)
    assert s.std_ms == pytest.approx(0.0, abs=1e-9)
    assert s.p99_dev_ms == pytest.approx(0.0, abs=1e-9) and s.gaps == ()


def test_alternating_jitter_gives_known_deviation_and_std():
    # periods alternate 19 and 21 ms: |dev| = 1 ms everywhere, std 1 ms, mean 20 ms
    periods = np.tile([0.019, 0.021], 50)
    t = np.concatenate([[0.0], np.cumsum(periods)])
    s = period_stats(t, 20.0)
    assert s.mean_period_ms == pytest.approx(20.0)
    assert s.std_ms == pytest.approx(1.0)
    assert s.p99_dev_ms == pytest.approx(1.0)
    assert (s.min_period_ms, s.max_period_ms) == pytest.approx((19.0, 21.0))
    assert np.allclose(deviations_ms(t, 20.0), 1.0)


def test_p99_is_numpys_linear_percentile_of_the_absolute_deviation():
    rng = np.random.default_rng(7)
    periods = 0.02 + rng.normal(0.0, 0.0005, 999)
    t = np.concatenate([[0.0], np.cumsum(periods)])
    expected = np.percentile(np.abs(periods * 1e3 - 20.0), 99)
    assert period_stats(t, 20.0).p99_dev_ms == pytest.approx(expected)


def test_a_lost_frame_is_a_gap_of_two_cycles_and_a_counter_jump():
    t = 0.02 * np.delete(np.arange(20), 7)          # frame 7 lost
    gaps = find_gaps(t, 20.0)
    assert len(gaps) == 1
    assert gaps[0].index == 6 and gaps[0].period_ms == pytest.approx(40.0)
    counters = np.delete(np.arange(20) % 15, 7)
    assert counter_jumps(counters, 15).tolist() == [7]


def test_gap_threshold_is_strictly_above_the_factor():
    t = np.array([0.0, 0.030, 0.0601])               # 30 ms is not a gap at 1.5 x 20 ms, 30.1 ms is
    assert [g.index for g in find_gaps(t, 20.0)] == [1]


def test_counters_wrap_at_the_modulus_and_repeats_are_jumps():
    wrap = np.array([12, 13, 14, 0, 1])
    assert counter_jumps(wrap, 15).size == 0
    assert counter_jumps(np.array([3, 4, 4, 5]), 15).tolist() == [2]     # the repeat
    assert counter_jumps(np.array([3, 5, 6]), 15).tolist() == [1]        # a skip
    assert counter_jumps(np.array([3]), 15).size == 0


def test_one_frame_has_a_count_but_no_period():
    s = period_stats(np.array([1.0]), 20.0)
    assert s.count == 1 and s.mean_period_ms is None and s.p99_dev_ms is None


def test_without_cycle_time_there_is_no_deviation_and_no_gap():
    s = period_stats(np.array([0.0, 0.5, 3.0]))
    assert s.mean_period_ms == pytest.approx(1500.0) and s.p99_dev_ms is None and s.gaps == ()


def test_latency_by_time_pairs_each_trigger_with_the_next_response_before_the_next_trigger():
    triggers = np.array([0.0, 0.02, 0.04, 0.06])
    responses = np.array([0.001, 0.0215, 0.0655])    # the trigger at 0.04 is not answered
    index, latency = match_responses(triggers, responses)
    assert index.tolist() == [0, 1, -1, 2]
    assert latency[[0, 1, 3]] * 1e3 == pytest.approx([1.0, 1.5, 5.5])
    assert math.isnan(latency[2])
    s = latency_stats(latency)
    assert (s.triggers, s.answered, s.unanswered) == (4, 3, 1)
    assert s.max_ms == pytest.approx(5.5) and s.p50_ms == pytest.approx(1.5)


def test_latency_by_log_position_handles_equal_timestamps():
    # a lockstep log: trigger and answer carry the same simulated time; order is the log's
    trigger_t = np.array([0.0, 0.02])
    response_t = np.array([0.0, 0.02])
    index, latency = match_responses(trigger_t, response_t, trigger_pos=np.array([2, 6]),
                                     response_pos=np.array([3, 7]))
    assert index.tolist() == [0, 1] and np.allclose(latency, 0.0)
    # an answer logged before its trigger belongs to the previous cycle
    index, _ = match_responses(trigger_t, response_t, trigger_pos=np.array([2, 6]),
                               response_pos=np.array([1, 7]))
    assert index.tolist() == [-1, 1]


def test_max_latency_turns_a_late_answer_into_unanswered():
    _, latency = match_responses(np.array([0.0, 0.02]), np.array([0.001, 0.035]), max_latency_s=0.010)
    assert latency_stats(latency).unanswered == 1


def test_no_answer_at_all():
    s = latency_stats(match_responses(np.array([0.0, 0.02]), np.array([]))[1])
    assert (s.answered, s.unanswered, s.p99_ms) == (0, 2, None)


def test_steps_back_and_repeated_stamps_are_found_by_position():
    from antishuffle.timing.analysis import repeated_stamps, steps_back

    t = np.array([0.0, 0.02, 0.019, 0.04, 0.04, 0.06])
    assert steps_back(t).tolist() == [2]
    assert repeated_stamps(t).tolist() == [4]
    assert steps_back(np.array([1.0])).size == 0 and repeated_stamps(np.zeros(0)).size == 0
