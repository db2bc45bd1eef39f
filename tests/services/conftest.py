"""Shared fixtures of the service tests: settings, scenario, and the offline reference run."""

from __future__ import annotations

import pytest

from antishuffle.closed_loop import run_closed_loop
from antishuffle.metrics import compute_metrics
from antishuffle.resources import config_file
from antishuffle.runtime import limit_blas_threads
from ecu.config import load_ecu_settings
from plant_sim.scenario import load_scenario


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread():
    limit_blas_threads()


@pytest.fixture(scope="session")
def settings():
    return load_ecu_settings(config_file("ecu.toml"))


@pytest.fixture(scope="session")
def paper():
    return load_scenario("paper")


@pytest.fixture(scope="session")
def offline_alqt(settings, paper):
    trace = run_closed_loop(paper, settings, "alqt")
    return {"controller": "alqt", "scenario": "paper", "segments": compute_metrics(trace, settings.regimes)}


