"""Frame-level timing requirements, checked on the logs of a realtime cross-process run:
ECU and plant as two OS processes on udp_multicast in a private network namespace
(``antishuffle.apps.crossprocess``, as tests/services/test_crossprocess.py runs it), each
recording its own log (plant.blf, ecu.blf).

The bounds are measured, with margin (2-core machine, no real-time priority, 10 s runs,
figures from the logs with the start-up left out):

    figure                                        idle [1]  light load [2]      busy [2]
    plant frames, p99 |period - 20 ms|            ~0.7 ms   0.4-2.2 ms          2.4-5.2 ms
    ASC_TorqueComp in the plant's log, p99 dev    -         0.6-2.8 ms          4.4-7.3 ms
    trigger -> answer, plant's log, p99 (max)     -         0.9-1.0 (5.1) ms    3.8-6.2 (7.6) ms
    trigger -> answer, the ECU's own log, p99     -         1.7-3.2 ms          4.4-6.9 ms

[1] docs/platform-notes.md. [2] CPU pressure 2-5 % and 20-30 % over the whole run (another
test suite on the same cores). "CPU pressure" is the share of time in which some task waited
for a CPU (/proc/pressure/cpu), sampled every 0.1 s while the plant ran (the time span of
its log). When another test suite shares the 2 cores the plant was seen to stall for
30-100 ms and answers to arrive after the next trigger: when the mean pressure was above
15 %, or a 1-s window above 30 %, a timing bound that fails (every trigger answered within
its period included) is reported as xfail with the measured figure. Frame loss and
corruption are asserted whatever the load.

The first 0.1 s of each log is start-up and left out: the plant's socket queues the
ECU's frames (sent before any input arrives) until its first cycle reads them at once.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest
from logs_helpers import PYTHON, REPO, child_env
from netns_probe import NETNS_COMMAND, private_netns_problem

from antishuffle.timing import (
    TimingRequirementError,
    analyze,
    assert_cycle_time,
    assert_latency,
    assert_no_gaps,
    load_log,
)

_problem = private_netns_problem()
pytestmark = pytest.mark.skipif(_problem is not None, reason=f"no private network namespace: {_problem}")

STARTUP_S = 0.1
PLANT_FRAMES = ["EMS_EngineData", "ESC_WheelSpeedRear", "ESC_WheelSpeedFront"]
PLANT_P99_DEV_MS = 6.0          # the plant's own 20 ms frames
ANSWER_P99_DEV_MS = 8.0         # ASC_TorqueComp as the plant receives it: trigger jitter + ECU step
LATENCY_P99_MS = 8.0            # trigger -> answer, plant's view and ECU's view
FUNCTIONAL_LATENCY_MS = 20.0    # functional: every trigger answered within its period
MAX_CPU_PRESSURE = 0.15         # mean over the run, or ...
WINDOW_SHARE = 0.5              # ... half the worst 1-s window (a burst of another process)


def _cpu_stall_us() -> int | None:
    """Total time (us) in which some task waited for a CPU, since boot; None without PSI."""
    try:
        some = Path("/proc/pressure/cpu").read_text().splitlines()[0]
    except OSError:
        return None
    return int(some.rsplit("total=", 1)[1])


class _PressureSampler(threading.Thread):
    """Samples the CPU stall total every 0.1 s with the wall clock (the logs' time base)."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.samples: list[tuple[float, int]] = []
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(0.1):
            stall = _cpu_stall_us()
            if stall is not None:
                self.samples.append((time.time(), stall))

    def pressure(self, start_s: float, end_s: float, window_s: float = 1.0) -> tuple[float, float] | None:
        """(mean, worst ``window_s`` window) share of time with a task waiting for a CPU,
        between ``start_s`` and ``end_s``."""
        inside = [(t, s) for t, s in self.samples if start_s <= t <= end_s]
        if len(inside) < 2:
            return None
        mean = (inside[-1][1] - inside[0][1]) / 1e6 / (inside[-1][0] - inside[0][0])
        worst = 0.0
        for i, (t, s) in enumerate(inside):
            later = [(u, v) for u, v in inside[i + 1:] if u - t >= window_s]
            if later:
                u, v = later[0]
                worst = max(worst, (v - s) / 1e6 / (u - t))
        return mean, worst


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("crossprocess-realtime")
    sampler = _PressureSampler()
    sampler.start()
    try:
        proc = subprocess.run([*NETNS_COMMAND, PYTHON, "-m", "antishuffle.apps.crossprocess", "--out", str(out),
                               "--pacing", "realtime"], capture_output=True, text=True, timeout=900,
                              env=child_env(), cwd=REPO)
    finally:
        sampler.done.set()
        sampler.join()
    assert proc.returncode == 0, f"cross-process run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    plant, ecu = load_log(out / "plant.blf"), load_log(out / "ecu.blf")
    # the pressure while the plant ran (its log's time span), not during the start-up
    measured = sampler.pressure(float(plant.timestamps.min()), float(plant.timestamps.max()))
    pressure = None if measured is None else max(measured[0], measured[1] * WINDOW_SHARE)
    figures = {"cpu_pressure_mean": None if measured is None else measured[0],
               "cpu_pressure_worst_1s": None if measured is None else measured[1],
               "plant": analyze(plant).to_json(), "ecu": analyze(ecu).to_json()}
    (out / "log-timing.json").write_text(json.dumps(figures, indent=2))
    artifacts = os.environ.get("ANTISHUFFLE_TEST_ARTIFACTS")
    if artifacts:
        shutil.copytree(out, Path(artifacts) / "timing-crossprocess-realtime", dirs_exist_ok=True)
    return {"out": out, "plant": plant, "ecu": ecu, "pressure": pressure, "figures": figures}


def _timing_bound(run, check) -> None:
    """Assert a timing bound; on an oversubscribed machine a failure is an xfail that says
    what was measured."""
    try:
        check()
    except TimingRequirementError as failure:
        if run["pressure"] is not None and run["pressure"] > MAX_CPU_PRESSURE:
            f = run["figures"]
            pytest.xfail(f"machine busy while the plant ran (CPU pressure mean {f['cpu_pressure_mean']:.0%}, "
                         f"worst 1 s {f['cpu_pressure_worst_1s']:.0%}): {str(failure).splitlines()[1].strip()}")
        raise


# -- always asserted ----------------------------------------------------------------------------

def test_no_frame_is_lost_or_corrupted(run):
    for side in ("plant", "ecu"):
        for name, m in run["figures"][side]["messages"].items():
            assert m["known"], f"{side}.blf has frames of {m['id']}, not in the DBC"
            assert (m["counter_jumps"], m["crc_errors"], m["dlc_errors"]) == (0, 0, 0), f"{side}.blf {name}: {m}"
    for name in PLANT_FRAMES:                  # each frame once: no udp echo in either log
        assert run["figures"]["plant"]["messages"][name]["count"] == 500
        assert run["figures"]["ecu"]["messages"][name]["count"] == 500


# -- timing bounds ---------------------------------------------------------------------------

def test_every_trigger_is_answered_within_its_period(run):
    assert run["figures"]["plant"]["latency"]["triggers"] == 500
    _timing_bound(run, lambda: assert_latency(run["plant"], trigger="ESC_WheelSpeedFront",
                                              response="ASC_TorqueComp", p99_ms=FUNCTIONAL_LATENCY_MS,
                                              max_unanswered=0, skip_s=STARTUP_S))


@pytest.mark.parametrize("message", PLANT_FRAMES)
def test_the_plant_sends_on_its_20_ms_cycle(run, message):
    _timing_bound(run, lambda: assert_cycle_time(run["plant"], message, period_ms=20,
                                                 p99_dev_ms=PLANT_P99_DEV_MS, skip_s=STARTUP_S))
    _timing_bound(run, lambda: assert_no_gaps(run["plant"], message, skip_s=STARTUP_S))


def test_the_ecu_answers_on_the_trigger_cycle(run):
    _timing_bound(run, lambda: assert_cycle_time(run["plant"], "ASC_TorqueComp", period_ms=20,
                                                 p99_dev_ms=ANSWER_P99_DEV_MS, skip_s=STARTUP_S))
    _timing_bound(run, lambda: assert_no_gaps(run["plant"], ["ASC_TorqueComp", "ASC_Status"], skip_s=STARTUP_S))


def test_trigger_to_answer_latency(run):
    # the plant's view: its trigger sent -> the answer received (two udp hops + one ECU step)
    _timing_bound(run, lambda: assert_latency(run["plant"], p99_ms=LATENCY_P99_MS, skip_s=STARTUP_S))
    # the ECU's view, from its own log: trigger received -> answer sent
    _timing_bound(run, lambda: assert_latency(run["ecu"], p99_ms=LATENCY_P99_MS, skip_s=STARTUP_S))
