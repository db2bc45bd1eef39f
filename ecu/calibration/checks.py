"""The value checks of a calibration write; ``CalibrationError``.

A write is validated in this order, and the first failure rejects all of it
(``CalibrationError`` names the parameter):

1. every key is in the table (ecu/calibration/table.py; other settings need a restart);
2. every value has the parameter's type and shape (JSON ``true`` or ``"0.4"`` is not a number;
   ``25.0`` is not an integer);
3. every value lies within the parameter's *calibration limits*, inclusive: what may change
   while the car drives, tighter than the start-up schema (e.g. N <= 100: the step's cost
   grows with N, about 5 ms at 100 and the whole 20 ms period at 500 on this machine); a
   weight is symmetric positive semidefinite (``ecu.weights``, the schema's own check);
4. the whole document then passes the schema the ECU loads at start (``ecu.config.EcuConfig``:
   R > 0, distinct thresholds, ordered slope bounds, max_covariance >= initial_covariance, ...).

Steps 2 and 3 are ``check_value``; 1 and 4 are ``CalibrationSet.with_changes``
(ecu/calibration/parameter_set.py).
"""

from __future__ import annotations

import math
import reprlib
from typing import Any

import numpy as np

from ecu.calibration.table import BOUNDS, INTEGER, NUMBER, WEIGHT, Parameter
from ecu.weights import weight_problem


class CalibrationError(ValueError):
    """A write that is refused: ``key`` names the parameter (empty for the whole write)."""

    def __init__(self, key: str, reason: str) -> None:
        self.key = key
        self.reason = reason
        super().__init__(f"{key}: {reason}" if key else reason)


_SHORT = reprlib.Repr()   # (keyword arguments only from Python 3.12)
_SHORT.maxlevel, _SHORT.maxlist, _SHORT.maxdict = 2, 4, 4
_SHORT.maxstring = _SHORT.maxlong = _SHORT.maxother = 30


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _describe_type(value: Any) -> str:
    """``list [1, 2, ...]``: short whatever the value (a 400-digit integer, a list nested a
    thousand deep), so that a reason never costs more than it says."""
    return f"{type(value).__name__} {_SHORT.repr(value)}"[:80]


def _as_float(v: Any) -> float | None:
    """``v`` as a finite float, or None (an integer too large for a float is not finite)."""
    try:
        f = float(v)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def check_value(param: Parameter, value: Any) -> Any:
    """``value`` as the parameter stores it (floats for numbers); raise ``CalibrationError``
    when its type, shape or range is wrong (steps 2 and 3 of the module docstring)."""
    key, low, high = param.key, param.low, param.high

    def number(v: Any, what: str = "") -> float:
        if not _is_number(v):
            raise CalibrationError(key, f"{what}must be a number, got {_describe_type(v)}")
        f = _as_float(v)
        if f is None:
            raise CalibrationError(key, f"{what}must be finite, got {_describe_type(v)}")
        return f

    if param.kind == NUMBER:
        v = number(value)
        if not low <= v <= high:
            raise CalibrationError(key, f"{v!r} is outside the calibration limits [{low:g}, {high:g}] {param.unit}")
        return v
    if param.kind == INTEGER:
        if isinstance(value, bool) or not isinstance(value, int):
            raise CalibrationError(key, f"must be an integer, got {_describe_type(value)}")
        if not low <= value <= high:
            raise CalibrationError(key, f"{_SHORT.repr(value)} is outside the calibration limits "
                                        f"[{low:g}, {high:g}] {param.unit}")
        return value
    if param.kind == BOUNDS:
        if not isinstance(value, list) or len(value) != 2:
            raise CalibrationError(key, f"must be [low, high], got {_describe_type(value)}")
        pair = [number(v, "each bound ") for v in value]
        if not low <= pair[0] < pair[1] <= high:
            raise CalibrationError(key, f"{pair} must satisfy {low:g} <= low < high <= {high:g}")
        return pair
    if param.kind == WEIGHT:
        if isinstance(value, list) and len(value) == 3 and all(_is_number(v) for v in value):
            diagonal = [number(v, "each entry ") for v in value]
            matrix = np.diag(diagonal)
            stored: list = diagonal
        elif (isinstance(value, list) and len(value) == 3
              and all(isinstance(row, list) and len(row) == 3 for row in value)):
            stored = [[number(v, "each entry ") for v in row] for row in value]
            matrix = np.array(stored)
        else:
            raise CalibrationError(key, f"must be a diagonal [a, b, c] or a 3x3 matrix [[..], [..], [..]], "
                                        f"got {_describe_type(value)}")
        if np.abs(matrix).max() > high:
            raise CalibrationError(key, f"an entry exceeds the calibration limit |entry| <= {high:g} {param.unit}")
        problem = weight_problem(matrix)
        if problem:
            raise CalibrationError(key, problem)
        return stored
    raise AssertionError(f"unknown parameter kind {param.kind}")
