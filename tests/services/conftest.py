"""Shared fixtures of the service tests: settings, scenario, and the offline reference run."""

from __future__ import annotations

import pytest

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import compute_metrics
from plant_sim.scenario import load_scenario


@pytest.fixture(scope="session")
def paper():
    return load_scenario("paper")


@pytest.fixture(scope="session")
def offline_alqt(settings, paper):
    trace = run_closed_loop(paper, settings, "alqt")
    return {"controller": "alqt", "scenario": "paper", "segments": compute_metrics(trace, settings.regimes)}


