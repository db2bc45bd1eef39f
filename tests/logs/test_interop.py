"""Other tools read what the project writes: can-utils' log2asc/asc2log convert its candump
log and the timing figures do not change; the cantools CLI decodes it with the DBC."""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from logs_helpers import REPO, periodic_frames

from antishuffle.service_support import enter_frame_log
from antishuffle.timing import analyze, load_log

CANUTILS = shutil.which("log2asc") and shutil.which("asc2log")
needs_canutils = pytest.mark.skipif(not CANUTILS, reason="can-utils not installed (apt-get install can-utils)")

FIGURES = ("count", "mean_period_ms", "std_ms", "min_period_ms", "max_period_ms", "p99_dev_ms", "gaps",
           "counter_jumps", "crc_errors")


@pytest.fixture(scope="module")
def project_candump(tmp_path_factory) -> Path:
    """A candump log written the way the ECU and the plant write ``--log x.log``, of a bus
    with jitter (up to +-2 ms), one lost ESC_WheelSpeedFront frame and one slow answer."""
    rng = np.random.default_rng(3)
    jitter = {k: float(rng.uniform(-0.002, 0.002)) for k in range(200)}
    frames = periodic_frames(cycles=200, jitter_s=jitter, drop={("ESC_WheelSpeedFront", 77)})
    path = tmp_path_factory.mktemp("interop") / "bus.log"
    with contextlib.ExitStack() as stack:
        writer = enter_frame_log(stack, path)
        for msg in sorted(frames, key=lambda m: m.timestamp):
            writer.on_message_received(msg)
    return path


def _interfaces(candump: Path) -> list[str]:
    return sorted({line.split()[1] for line in candump.read_text().splitlines() if line.strip()})


def _figures(path: Path) -> dict:
    data = analyze(load_log(path)).to_json()
    return {"messages": {name: {k: m[k] for k in FIGURES} for name, m in data["messages"].items()},
            "latency": {k: v for k, v in data["latency"].items()}}


def _assert_same(a: dict, b: dict, abs_ms: float) -> None:
    assert a["messages"].keys() == b["messages"].keys()
    for name in a["messages"]:
        for key in FIGURES:
            x, y = a["messages"][name][key], b["messages"][name][key]
            assert x == pytest.approx(y, abs=abs_ms), f"{name}.{key}: {x} vs {y}"
    for key, x in a["latency"].items():
        y = b["latency"][key]
        assert x == pytest.approx(y, abs=abs_ms) if isinstance(x, float) else x == y, f"latency.{key}"


@needs_canutils
def test_log2asc_and_back_keep_the_timing_figures(project_candump, tmp_path):
    asc = tmp_path / "bus.asc"
    back = tmp_path / "back.log"
    subprocess.run(["log2asc", "-I", str(project_candump), "-O", str(asc), *_interfaces(project_candump)],
                   check=True, capture_output=True)
    subprocess.run(["asc2log", "-I", str(asc), "-O", str(back)], check=True, capture_output=True)
    original = _figures(project_candump)
    assert original["messages"]["ESC_WheelSpeedFront"]["gaps"] == 1          # the lost frame
    assert original["messages"]["ESC_WheelSpeedFront"]["counter_jumps"] == 1
    assert original["latency"]["unanswered"] == 0
    # six decimals in every file: the figures agree to the microsecond
    _assert_same(original, _figures(asc), abs_ms=2e-3)
    _assert_same(original, _figures(back), abs_ms=2e-3)
    assert len(load_log(back)) == len(load_log(project_candump))


def test_cantools_decodes_the_project_candump(project_candump):
    beside_python = Path(sys.executable).parent / "cantools"    # the venv's console script
    cantools = str(beside_python) if beside_python.exists() else shutil.which("cantools")
    if cantools is None:
        pytest.skip("the cantools command is not installed")
    head = "\n".join(project_candump.read_text().splitlines()[:10]) + "\n"
    proc = subprocess.run([cantools, "decode", "--single-line", str(REPO / "dbc" / "antishuffle.dbc")],
                          input=head, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 10
    assert all(" :: " in line for line in lines)
    assert any("ESC_WheelSpeedFront(CRC:" in line and "WheelSpeedFL: 16.5 rad/s" in line for line in lines)
    assert any("EMS_EngineData(" in line and "EngineSpeed: 2000.0 rpm" in line for line in lines)
    assert any("ASC_TorqueComp(" in line and "TorqueComp: 1.5 Nm" in line for line in lines)
    assert not any("Unknown frame id" in line for line in lines)


# -- lockstep logs carry a date ------------------------------------------------------------------

GOLDEN_START_S = 1_767_225_600.0          # tests/data/golden-scenario.toml: --start-time 2026-01-01T00:00:00Z


def test_a_lockstep_log_is_dated_from_its_start_time_and_the_blf_header_says_so(tmp_path):
    import can
    from logs_helpers import GOLDEN_LOG

    with can.BLFReader(str(GOLDEN_LOG)) as reader:
        assert reader.start_timestamp == GOLDEN_START_S
        first = next(iter(reader))
    assert first.timestamp == GOLDEN_START_S
    # without --start-time: the run's wall-clock start
    import time

    from antishuffle.apps.bus_loop import run_over_bus
    from antishuffle.resources import config_file
    from ecu.config import load_ecu_settings
    from plant_sim.scenario import load_scenario

    scenario = load_scenario(REPO / "tests/data/golden-scenario.toml")
    before = time.time()
    log = tmp_path / "now.blf"
    run_over_bus(scenario, load_ecu_settings(config_file("ecu.toml")), "alqt",
                 {"interface": "virtual", "channel": "dated-now"}, log_path=log)
    frames = load_log(log)
    assert before - 0.001 <= frames.timestamps[0] <= time.time()
    assert frames.timestamps[-1] - frames.timestamps[0] == pytest.approx(scenario.duration_s - 0.02, abs=1e-3)


@needs_canutils
def test_the_demo_log_through_candump_and_log2asc_keeps_counts_and_mean_periods(tmp_path):
    """BLF -> candump (python-can) -> can-utils log2asc -> antishuffle timing: one ASC header,
    the same frame count and, per message, the same mean period (within 0.01 ms) as the BLF.
    (A log dated 1970 from 0 s made log2asc print a header per frame of the first second and
    fold that second onto 0.)"""
    import can
    from logs_helpers import GOLDEN_LOG

    candump = tmp_path / "bus.log"
    with can.BLFReader(str(GOLDEN_LOG)) as reader, can.Logger(str(candump)) as writer:
        for msg in reader:
            writer.on_message_received(msg)
    asc = tmp_path / "bus.asc"
    subprocess.run(["log2asc", "-I", str(candump), "-O", str(asc), *_interfaces(candump)], check=True,
                   capture_output=True)
    assert sum(line.startswith("date ") for line in asc.read_text().splitlines()) == 1
    blf, converted = analyze(load_log(GOLDEN_LOG)).to_json(), analyze(load_log(asc)).to_json()
    assert converted["frames"] == blf["frames"] and converted["damage"] == []
    for name, m in blf["messages"].items():
        c = converted["messages"][name]
        assert c["count"] == m["count"], name
        assert c["mean_period_ms"] == pytest.approx(m["mean_period_ms"], abs=0.01), name
        assert c["mean_period_ms"] == pytest.approx(20.0 if m["cycle_ms"] == 20 else m["cycle_ms"], abs=0.01)
