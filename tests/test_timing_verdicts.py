"""The timing-verdict helper itself: met, excused within a derived bound (on the figure or on
its remainder), failed beyond it; the records it leaves are removed so the session's summary
shows only real figures."""

from __future__ import annotations

import pytest
from timing_verdicts import VERDICTS, Baseline, check_timing

LATENESS = Baseline("a sleeper's lateness p99", 1.0, "ms")


@pytest.fixture(autouse=True)
def _own_records():
    kept = len(VERDICTS)
    yield
    del VERDICTS[kept:]


def test_within_the_requirement_is_met():
    assert check_timing("f", 7.9, unit="ms", requirement=8.0, baseline=LATENESS, derived=10.0) == "met"


def test_within_the_derived_bound_is_excused_and_recorded():
    assert check_timing("f", 9.5, unit="ms", requirement=8.0, baseline=LATENESS, derived=10.0) == "excused"
    assert VERDICTS[-1]["verdict"] == "excused" and VERDICTS[-1]["baseline"] == str(LATENESS)


def test_beyond_the_derived_bound_fails():
    with pytest.raises(pytest.fail.Exception, match="required <= 8 ms; bound derived"):
        check_timing("f", 10.5, unit="ms", requirement=8.0, baseline=LATENESS, derived=10.0)


def test_a_remainder_is_what_the_derived_bound_holds():
    # the figure far beyond the bound, but without the samples the baseline explains within it
    assert check_timing("f", 18.0, unit="ms", requirement=8.0, baseline=LATENESS, derived=10.0,
                        remainder=("without 6 stalled periods", 1.2)) == "excused"
    assert VERDICTS[-1]["remainder"] == "1.2 ms without 6 stalled periods"
    # a remainder still beyond the bound fails, whatever the figure
    with pytest.raises(pytest.fail.Exception, match="11 ms without 6 stalled periods"):
        check_timing("f", 18.0, unit="ms", requirement=8.0, baseline=LATENESS, derived=10.0,
                     remainder=("without 6 stalled periods", 11.0))
    # a figure within its requirement is met, whatever its remainder
    assert check_timing("f", 7.0, unit="ms", requirement=8.0, baseline=LATENESS, derived=10.0,
                        remainder=("without 6 stalled periods", 11.0)) == "met"


def test_higher_is_better():
    assert check_timing("f", 0.9, unit="", requirement=0.95, derived=0.8, higher_is_better=True) == "excused"
    with pytest.raises(pytest.fail.Exception):
        check_timing("f", 0.7, unit="", requirement=0.95, derived=0.8, higher_is_better=True)
