"""Fixtures of the log, replay and timing tests (helpers: logs_helpers.py)."""

from __future__ import annotations

import pytest

from antishuffle.runtime import limit_blas_threads


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread():
    """The ECU core runs in-process in the replay tests (shared/docs/pitfalls.md: BLAS)."""
    limit_blas_threads()
