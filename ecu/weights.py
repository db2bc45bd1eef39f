"""The LQ weights of Table I as matrices, and their one check.

The cost of eq. 6 needs Q and F symmetric positive semidefinite and R positive definite.

The start-up schema (``ecu.config``), online calibration (``ecu.calibration.checks``) and
the RHLQT solver's own check (``ecu.rhlqt.check_weights``) all ask ``weight_problem``, with
one tolerance: symmetry and the smallest eigenvalue to 1e-12 of the largest entry.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

_RELATIVE_TOLERANCE = 1e-12


def as_weight_matrix(value: Sequence, name: str, size: int = 3) -> np.ndarray:
    """A ``size`` x ``size`` weight given as its diagonal ``[a, b, c]`` or as a full nested
    list; ``ValueError`` naming ``name`` for any other shape or a non-finite entry."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (size,):
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise ValueError(f"{name} must be a diagonal [a, b, c] or a {size}x{size} matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has a non-finite entry")
    return arr


def weight_problem(weight: np.ndarray, *, definite: bool = False) -> str | None:
    """None for a symmetric positive semidefinite (``definite``: positive definite) square
    matrix, else what is wrong: ``"must be symmetric"``, ``"must be positive semidefinite
    (smallest eigenvalue ...)"``."""
    if weight.ndim != 2 or weight.shape[0] != weight.shape[1]:
        return f"must be square, got shape {weight.shape}"
    scale = max(1.0, float(np.abs(weight).max()))
    if not np.all(np.abs(weight - weight.T) <= _RELATIVE_TOLERANCE * scale):
        return "must be symmetric"
    smallest = float(np.linalg.eigvalsh(weight).min())
    if definite and not smallest > 0.0:
        return f"must be positive definite (smallest eigenvalue {smallest:.4g})"
    if smallest < -_RELATIVE_TOLERANCE * scale:
        return f"must be positive semidefinite (smallest eigenvalue {smallest:.4g})"
    return None
