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


def pytest_terminal_summary(terminalreporter):
    """Every timing figure checked in this session, with its verdict: met, excused (with the
    bound derived from the same run and its measured reason), or failed."""
    from timing_verdicts import summary_lines

    lines = summary_lines()
    if lines:
        terminalreporter.section("timing figures (requirement; derived bound and measured reason where excused)")
        for line in lines:
            terminalreporter.write_line(line)
