"""check_value, one parameter kind at a time: what is stored, and the exact reason a value is
refused (the key, what is wrong, the value it got); limits are inclusive."""

from __future__ import annotations

import math

import pytest

from ecu.calibration.checks import CalibrationError, check_value
from ecu.calibration.table import BOUNDS, INTEGER, NUMBER, WEIGHT, Parameter

R = Parameter("regimes/wet/R", ("regimes", 1, "R"), NUMBER, "1/(N m)^2", 1.0e-6, 1.0e3, "")
N = Parameter("controller/horizon_steps", ("controller", "horizon_steps"), INTEGER, "steps", 1, 100, "")
SLOPES = Parameter("rls/slope_bounds", ("rls", "slope_bounds"), BOUNDS, "1", 0.0, 200.0, "")
Q = Parameter("regimes/wet/Q", ("regimes", 1, "Q"), WEIGHT, "1/(rad/s)^2", 0.0, 1.0e6, "")


@pytest.mark.parametrize("param, value, stored", [
    (R, 0.4, 0.4), (R, 1, 1.0), (R, 1.0e-6, 1.0e-6), (R, 1.0e3, 1.0e3),
    (N, 25, 25), (N, 1, 1), (N, 100, 100),
    (SLOPES, [1.0, 5.0], [1.0, 5.0]), (SLOPES, [0, 200], [0.0, 200.0]),
    (Q, [1, 2.5, 3], [1.0, 2.5, 3.0]), (Q, [0.0, 0.0, 1.0e6], [0.0, 0.0, 1.0e6]),
    (Q, [[2, 1, 0], [1, 2, 0], [0, 0, 1]], [[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0]]),
])
def test_a_valid_value_is_stored_as_floats(param, value, stored):
    got = check_value(param, value)
    assert got == stored
    assert type(got) is type(stored)
    if isinstance(stored, list):
        flat = [x for row in got for x in (row if isinstance(row, list) else [row])]
        assert all(type(x) is float for x in flat)


@pytest.mark.parametrize("param, value, reason", [
    (R, 0.0, "0.0 is outside the calibration limits [1e-06, 1000] 1/(N m)^2"),
    (R, 1000.5, "1000.5 is outside the calibration limits [1e-06, 1000] 1/(N m)^2"),
    (R, "0.4", "must be a number, got str '0.4'"),
    (R, True, "must be a number, got bool True"),
    (R, math.nan, "must be finite, got float nan"),
    (R, 10 ** 400, "must be finite, got int 1000000000000...00000000000000"),   # 30 characters of 401
    (N, 0, "0 is outside the calibration limits [1, 100] steps"),
    (N, 101, "101 is outside the calibration limits [1, 100] steps"),
    (N, 25.0, "must be an integer, got float 25.0"),
    (N, True, "must be an integer, got bool True"),
    (SLOPES, [5.0, 5.0], "[5.0, 5.0] must satisfy 0 <= low < high <= 200"),
    (SLOPES, [-1, 5], "[-1.0, 5.0] must satisfy 0 <= low < high <= 200"),
    (SLOPES, [1, 201], "[1.0, 201.0] must satisfy 0 <= low < high <= 200"),
    (SLOPES, [1.0], "must be [low, high], got list [1.0]"),
    (SLOPES, 5.0, "must be [low, high], got float 5.0"),
    (SLOPES, (1.0, 2.0), "must be [low, high], got tuple (1.0, 2.0)"),
    (SLOPES, ["a", 1.0], "each bound must be a number, got str 'a'"),
    (SLOPES, [math.inf, 1.0], "each bound must be finite, got float inf"),
    (Q, [1.0, math.nan, 1.0], "each entry must be finite, got float nan"),
    (Q, [[1, "a", 0], [0, 1, 0], [0, 0, 1]], "each entry must be a number, got str 'a'"),
    (Q, [1, "a", 3], "must be a diagonal [a, b, c] or a 3x3 matrix [[..], [..], [..]], got list [1, 'a', 3]"),
    (Q, [[1, 0, 0], [0, 1, 0]], "must be a diagonal [a, b, c] or a 3x3 matrix [[..], [..], [..]], "
                                "got list [[1, 0, 0], [0, 1, 0]]"),
    (Q, [1.0, 2.0, 2.0e6], "an entry exceeds the calibration limit |entry| <= 1e+06 1/(rad/s)^2"),
    (Q, [-2.0e6, 2.0, 2.0], "an entry exceeds the calibration limit |entry| <= 1e+06 1/(rad/s)^2"),
    (Q, [1.0, -1.0, 1.0], "must be positive semidefinite (smallest eigenvalue -1)"),
])
def test_a_refused_value_names_the_key_and_the_reason(param, value, reason):
    with pytest.raises(CalibrationError) as info:
        check_value(param, value)
    assert (info.value.key, info.value.reason) == (param.key, reason)
    assert str(info.value) == f"{param.key}: {reason}"


def test_a_parameter_of_an_unknown_kind_is_a_programming_error():
    bogus = Parameter("x/y", ("x", "y"), "matrix4", "1", 0.0, 1.0, "")
    with pytest.raises(AssertionError, match="unknown parameter kind matrix4"):
        check_value(bogus, 0.5)
