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
