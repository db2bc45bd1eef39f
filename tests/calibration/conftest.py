"""Fixtures of the calibration tests: settings, a short wet scenario, test certificates."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from antishuffle.apps.bus_loop import run_over_bus
from antishuffle.telemetry.sink import RecordingSink
from ecu.calibration.parameter_set import CalibrationSet
from plant_sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def initial(settings) -> CalibrationSet:
    return CalibrationSet.from_settings(settings)


@pytest.fixture(scope="session")
def wet_scenario():
    """3 s of config/calibration/wet-tipins.toml: a tip-in to 90 Nm at 1 s on wet asphalt."""
    return dataclasses.replace(load_scenario(REPO / "config" / "calibration" / "wet-tipins.toml"), duration_s=3.0)


@pytest.fixture(scope="session")
def certs(tmp_path_factory) -> Path:
    """Throw-away CA, ECU and client certificates (calib-writer, calib-viewer), made now."""
    if shutil.which("openssl") is None:
        pytest.fail("the openssl command is needed to make the test certificates (apt-get install openssl)")
    out = tmp_path_factory.mktemp("certs")
    subprocess.run([sys.executable, str(REPO / "scripts" / "gen-test-certs"), str(out)], check=True,
                   capture_output=True)
    return out


@pytest.fixture(scope="session")
def reference(wet_scenario, settings):
    """The ECU's telemetry of a lockstep run of ``wet_scenario`` (alqt, seed 5) without any
    calibration: what a calibrated run must equal up to its change."""
    sink = RecordingSink()
    run_over_bus(wet_scenario, settings, "alqt", {"interface": "virtual", "channel": "calib-ref"},
                 seed=5, ecu_telemetry=sink)
    return sink.samples
