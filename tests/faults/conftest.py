"""Fixtures of the fault tests: settings and a short scenario (the dry tip-in)."""

from __future__ import annotations

import dataclasses

import pytest

from plant_sim.scenario import load_scenario


@pytest.fixture(scope="session")
def dry_tip_in():
    """The paper scenario's first 2.4 s: the dry-asphalt tip-in at 0.3 s."""
    return dataclasses.replace(load_scenario("paper"), duration_s=2.4)


