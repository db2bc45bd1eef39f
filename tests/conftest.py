"""Fixtures every test directory shares: one BLAS thread (as in the ECU), the shipped ECU settings."""

from __future__ import annotations

import os

import dask.config
import pytest

from antishuffle.resources import config_file
from antishuffle.runtime import limit_blas_threads
from ecu.config import load_ecu_settings


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread():
    limit_blas_threads()


# What libraries set in this process by design (put back after the test, not a failure):
# pytest its current test; a Dask LocalCluster's nanny its workers' variables before it
# spawns them (distributed/nanny.py: pre-spawn-environ, PYTHONHASHSEED) and its process titles.
def _set_by_libraries() -> set[str]:
    # read when needed: distributed's defaults join dask's config only once distributed is imported
    return {"PYTEST_CURRENT_TEST", "PYTHONHASHSEED", "__DASK_PARENT_PID",
            *dask.config.get("distributed.nanny.pre-spawn-environ", {})}


@pytest.fixture(autouse=True)
def _environment_unchanged():
    """A test that changes this process's environment behind monkeypatch's back changes every
    test after it (an ANTISHUFFLE_BACKEND=reference left behind once ran the rest of the suite,
    and every command the tests start, on the slow reference backend): put it back and fail."""
    before = dict(os.environ)
    yield
    changed = {k for k in before.keys() | os.environ.keys() if before.get(k) != os.environ.get(k)}
    if changed:
        os.environ.clear()
        os.environ.update(before)
    changed -= _set_by_libraries()
    if changed:
        pytest.fail(f"the test changed the environment of the test process: {', '.join(sorted(changed))} "
                    f"(use monkeypatch.setenv/delenv)", pytrace=False)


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
