"""Fixtures every test directory shares: one BLAS thread (as in the ECU), the shipped ECU settings."""

from __future__ import annotations

import pytest

from antishuffle.resources import config_file
from antishuffle.runtime import limit_blas_threads
from ecu.config import load_ecu_settings


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread():
    limit_blas_threads()


@pytest.fixture(scope="session")
def settings():
    return load_ecu_settings(config_file("ecu.toml"))
