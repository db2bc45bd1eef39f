"""One check of the LQ weights (ecu.weights), asked by the schema, by calibration and by the
RHLQT solver alike."""

from __future__ import annotations

import numpy as np
import pytest

from ecu.weights import as_weight_matrix, weight_problem


def test_a_diagonal_or_a_full_matrix():
    assert np.array_equal(as_weight_matrix([1, 2, 3], "Q"), np.diag([1.0, 2.0, 3.0]))
    full = [[2, 1, 0], [1, 2, 0], [0, 0, 1]]
    assert np.array_equal(as_weight_matrix(full, "Q"), np.array(full, dtype=float))
    for bad, reason in (([1, 2], "shape"), ([[1, 2], [3, 4]], "shape"), ([1, float("nan"), 3], "non-finite")):
        with pytest.raises(ValueError, match=reason):
            as_weight_matrix(bad, "Q")


@pytest.mark.parametrize("matrix, definite, problem", [
    (np.diag([1.0, 0.0, 2.0]), False, None),
    (np.diag([1.0, 0.0, 2.0]), True, "positive definite"),
    (np.diag([1.0, -1e-3, 2.0]), False, "positive semidefinite"),
    (np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), False, "symmetric"),
    (np.array([[1e6, 1e-7, 0.0], [0.0, 1e6, 0.0], [0.0, 0.0, 1e6]]), False, None),   # 1e-13 of the scale
    (np.array([[1.0, 1e-9, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), False, "symmetric"),
    (np.array([[0.5]]), True, None),
])
def test_weight_problem(matrix, definite, problem):
    found = weight_problem(matrix, definite=definite)
    assert (found is None) if problem is None else (problem in found)


def test_schema_calibration_and_solver_give_the_same_verdict(settings):
    """The same asymmetric Q is refused everywhere, for the same reason."""
    from antishuffle.config.loader import ConfigError, validate_model
    from ecu.calibration.checks import CalibrationError, check_value
    from ecu.calibration.parameter_set import CalibrationSet
    from ecu.config import EcuConfig
    from ecu.linearize import output_matrix
    from ecu.rhlqt import check_weights

    bad = [[10.0, 1.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 200.0]]
    calibration = CalibrationSet.from_settings(settings)
    document = {**calibration.document, "regimes": [{**r, "Q": bad} for r in calibration.document["regimes"]]}
    with pytest.raises(ConfigError, match="Q must be symmetric"):
        validate_model(EcuConfig, document, settings.source)
    with pytest.raises(CalibrationError, match="regimes/wet/Q: must be symmetric"):
        check_value(calibration.parameters["regimes/wet/Q"], bad)
    regime = settings.regime("wet")
    with pytest.raises(ValueError, match="Q must be symmetric"):
        check_weights(output_matrix(settings.params), np.array(bad), regime.input_weight, regime.terminal_weight)


def test_a_weight_is_a_float_matrix_whatever_its_entries():
    weight = as_weight_matrix([1, 2, 3], "Q")
    assert weight.dtype == np.float64 and np.array_equal(weight, np.diag([1.0, 2.0, 3.0]))


@pytest.mark.parametrize("shape", [(3,), (2, 3), (3, 3, 1)])
def test_only_a_square_matrix_is_a_weight(shape):
    assert weight_problem(np.ones(shape)) == f"must be square, got shape {shape}"


def test_the_tolerances_are_relative_to_the_largest_entry_at_least_one():
    """Symmetry and semidefiniteness to 1e-12 of max(1, largest |entry|), the bounds inclusive."""
    off = np.eye(3)
    off[0, 1] = 1e-12
    assert weight_problem(off) is None                           # exactly the tolerance: symmetric
    small = np.diag([0.1, 0.1, 0.1])
    small[0, 1] = 0.1 + 1.5e-12                                  # entries below 1: the tolerance stays 1e-12
    small[1, 0] = 0.1
    assert weight_problem(small) == "must be symmetric"
    assert weight_problem(np.diag([1.0, 1.0, -1e-12])) is None   # exactly the tolerance: semidefinite
    assert weight_problem(np.diag([1.0, 1.0, -1.5e-12])).startswith("must be positive semidefinite")
    assert weight_problem(np.diag([1e6, 1e6, -1e-7])) is None    # 1e-12 of 1e6
    assert weight_problem(np.diag([1e6, 1e6, -2e-6])).startswith("must be positive semidefinite")
