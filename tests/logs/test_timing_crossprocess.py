"""Frame-level timing requirements, checked on the logs of a realtime cross-process run:
ECU and plant as two OS processes on udp_multicast in a private network namespace
(``antishuffle.apps.crossprocess``, normal scheduling), each recording its own log
(plant.blf, ecu.blf); ``timing.json`` holds ``antishuffle timing`` of both, the first 0.1 s
(start-up) left out.

Functional, asserted whatever the load: no frame lost or corrupted, each frame once in each
log, every trigger answered (in the ECU's own log: an answer before the next trigger), time
stamps undamaged in both logs (never back, no repeated stamp, no answer stamped before its
trigger).

Timing figures (``timing_verdicts.check_timing``): each has its requirement, and a bound
derived from a baseline measured in the same run, on the same cores: a bare 20 ms sleeper
(the plant's pacing, without its work) runs in this test's process while the pair runs;
its wake-up lateness is what the machine's load alone does to a 20 ms task. A period
differs from 20 ms by the difference of two wake-ups, a trigger -> answer latency holds two
(the ECU's and the plant's): the derived bounds are the requirement plus twice the
sleeper's p99 lateness. Beyond that a figure fails, loaded or not; within it, it passes as
"excused", printed with its figures in the session summary.

A stall of the machine (the hypervisor holding a vCPU for tens of ms) does more than add
lateness: the trigger comes late, the ECU meanwhile sends its deadline answer, then the
trigger's own -- two or three answer periods far off 20 ms per stall, enough to move a p99
over 500 periods. So a bare sleeper pinned to each CPU notes its stalls (wake-ups later than
the ECU's deadline margin, in wall-clock time, as the logs are stamped); the answer-period
p99 is then also computed without the periods those stalls touched, and only that remainder
is held to the derived bound. A late answer no stall explains still fails.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time

import numpy as np
import pytest
from logs_helpers import PYTHON, REPO, child_env
from netns_probe import NETNS_COMMAND, private_netns_problem
from timing_verdicts import Baseline, check_timing

from antishuffle.apps.crossprocess import STARTUP_S
from antishuffle.bus import MessageCodec, load_database
from antishuffle.resources import config_file
from antishuffle.timing import load_log
from antishuffle.timing.summary import kept_positions
from ecu.service_config import load_ecu_service_config

_problem = private_netns_problem()
pytestmark = pytest.mark.skipif(_problem is not None, reason=f"no private network namespace: {_problem}")

CYCLES = 500
PERIOD_MS = 20.0
PLANT_FRAMES = ["EMS_EngineData", "ESC_WheelSpeedRear", "ESC_WheelSpeedFront"]
PLANT_P99_DEV_MS = 6.0          # the plant's own 20 ms frames
ANSWER_P99_DEV_MS = 8.0         # ASC_TorqueComp as the plant receives it: trigger jitter + ECU step
LATENCY_P99_MS = 8.0            # trigger -> answer, plant's view and ECU's view
MEAN_PERIOD_TOL_MS = 0.2        # 1 % of the cycle
ANSWER_WITHIN_MS = 20.0         # every trigger answered within its period
MAX_TOUCHED_SHARE = 0.1         # stalls touching more periods: a machine this busy excuses nothing
# a trigger later than this gets the ECU's deadline answer first: the stalls that displace answers
DEADLINE_MARGIN_MS = load_ecu_service_config(config_file("services", "ecu-udp.toml")).task.deadline_margin_s * 1e3


class Sleeper(threading.Thread):
    """A bare 20 ms task on absolute deadlines, skipping ahead after a whole period late
    (as the plant's Ratekeeper): how late it wakes up, and its mean period.  ``cpu``: pinned
    to that CPU (a stall of one vCPU is seen only there)."""

    def __init__(self, cpu: int | None = None) -> None:
        super().__init__(daemon=True)
        self.cpu = cpu
        self.lateness_ms: list[float] = []
        self.wakeups: list[float] = []
        self.wakeups_wall_s: list[float] = []    # the same wake-ups in the logs' clock
        self.done = threading.Event()

    def run(self) -> None:
        if self.cpu is not None:
            os.sched_setaffinity(0, {self.cpu})   # 0: this thread
        period = PERIOD_MS / 1e3
        deadline = time.monotonic() + period
        while not self.done.is_set():
            time.sleep(max(0.0, deadline - time.monotonic()))
            now = time.monotonic()
            self.wakeups_wall_s.append(time.time())
            self.lateness_ms.append((now - deadline) * 1e3)
            self.wakeups.append(now)
            deadline = (now if now - deadline > period else deadline) + period

    def baseline(self) -> Baseline:
        return Baseline("a bare 20 ms sleeper's wake-up lateness p99, same run", self.p99_ms, "ms")

    def stalls_wall_s(self, beyond_ms: float) -> list[tuple[float, float]]:
        """(start, end) in wall-clock seconds of each wake-up later than ``beyond_ms``."""
        return [(wall - late / 1e3, wall) for wall, late in zip(self.wakeups_wall_s, self.lateness_ms)
                if late > beyond_ms]

    @property
    def p99_ms(self) -> float:
        return float(np.percentile(self.lateness_ms, 99))

    @property
    def mean_period_excess_ms(self) -> float:
        return float(np.diff(self.wakeups).mean() * 1e3 - PERIOD_MS)

    @property
    def gaps(self) -> int:
        return int((np.diff(self.wakeups) * 1e3 > 1.5 * PERIOD_MS).sum())


def periods_touched(stamps_s: np.ndarray, stalls_s: list[tuple[float, float]], reach_s: float) -> np.ndarray:
    """Per period ``[t_k, t_k+1]``: True if it overlaps a stall or the ``reach_s`` after it
    (the answers a stall displaces come up to a period and the ECU's margin after it ends)."""
    touched = np.zeros(max(0, stamps_s.size - 1), dtype=bool)
    for start_s, end_s in stalls_s:
        touched |= (stamps_s[1:] >= start_s) & (stamps_s[:-1] <= end_s + reach_s)
    return touched


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("crossprocess-realtime")
    sleeper = Sleeper()
    watchers = [Sleeper(cpu) for cpu in sorted(os.sched_getaffinity(0))]
    for s in (sleeper, *watchers):
        s.start()
    try:
        proc = subprocess.run([*NETNS_COMMAND, PYTHON, "-m", "antishuffle.apps.crossprocess", "--out", str(out),
                               "--pacing", "realtime"], capture_output=True, text=True, timeout=900,
                              env=child_env(), cwd=REPO)
    finally:
        for s in (sleeper, *watchers):
            s.done.set()
            s.join()
    assert proc.returncode == 0, f"cross-process run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    timing = json.loads((out / "timing.json").read_text())
    timing["sleeper"] = {"lateness_p99_ms": sleeper.p99_ms, "mean_period_excess_ms": sleeper.mean_period_excess_ms,
                         "gaps": sleeper.gaps, "wakeups": len(sleeper.wakeups),
                         "stalls_wall_s": {w.cpu: w.stalls_wall_s(DEADLINE_MARGIN_MS) for w in watchers}}
    (out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    artifacts = os.environ.get("ANTISHUFFLE_TEST_ARTIFACTS")
    if artifacts:
        shutil.copytree(out, os.path.join(artifacts, "timing-crossprocess-realtime"), dirs_exist_ok=True)
    return {"timing": timing, "plant": timing["logs"]["plant"], "ecu": timing["logs"]["ecu"], "sleeper": sleeper,
            "stalls_wall_s": merged([st for w in watchers for st in w.stalls_wall_s(DEADLINE_MARGIN_MS)]),
            # stalls that lengthen a period beyond 1.5 cycles, seen by any of the sleepers
            "long_stalls": len(merged([st for w in (sleeper, *watchers) for st in w.stalls_wall_s(PERIOD_MS / 2)])),
            "plant_log": out / "plant.blf"}


def merged(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Overlapping (start, end) intervals as one: a stall of the whole machine, seen on each CPU."""
    out: list[tuple[float, float]] = []
    for start, end in sorted(intervals):
        if out and start <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], end))
        else:
            out.append((start, end))
    return out


# -- functional: always asserted ----------------------------------------------------------------

def test_no_frame_is_lost_or_corrupted(run):
    for side in ("plant", "ecu"):
        for name, m in run[side]["messages"].items():
            assert m["known"], f"{side}.blf has frames of {m['id']}, not in the DBC"
            assert (m["counter_jumps"], m["crc_errors"], m["dlc_errors"]) == (0, 0, 0), f"{side}.blf {name}: {m}"
    # each frame once: no udp echo in either log (a 20 ms message has one frame per cycle)
    for name in PLANT_FRAMES:
        assert run["timing"]["plant_cycles"] == CYCLES
        assert CYCLES - 10 <= run["plant"]["messages"][name]["count"] <= CYCLES
        assert CYCLES - 10 <= run["ecu"]["messages"][name]["count"] <= CYCLES


def test_every_trigger_is_answered(run):
    """Every trigger frame ran an ECU cycle (which sends its answer); whether the answer came
    before the next trigger is a timing figure (below)."""
    t = run["timing"]
    assert t["ecu_cycles"] - t["ecu_timer_cycles"] == CYCLES, t
    assert t["plant_answered"] + t["plant_answered_late"] + t["plant_unanswered"] == CYCLES


def test_time_stamps_tell_the_truth_in_both_logs(run):
    for side in ("plant", "ecu"):
        log = run[side]
        assert log["damage"] == [], f"{side}.blf: {[d['text'] for d in log['damage']]}"
        assert log["latency"]["negative"] == 0 and log["latency"]["min_ms"] >= 0.0


# -- timing figures: requirement, or a bound derived from the same run's baseline ----------------

def _long_stalls(run) -> Baseline:
    return Baseline("stalls of the machine that lengthen a period beyond 1.5 cycles (bare sleepers, "
                    "one free, one pinned to each CPU), same run", run["long_stalls"], "")


def _p99_bound(requirement: float, run) -> float:
    return requirement + 2.0 * run["sleeper"].p99_ms


@pytest.mark.parametrize("message", PLANT_FRAMES)
def test_the_plant_sends_on_its_20_ms_cycle(run, message):
    m = run["plant"]["messages"][message]
    sleeper = run["sleeper"]
    check_timing(f"plant {message} p99 |period - 20 ms|", m["p99_dev_ms"], unit="ms",
                 requirement=PLANT_P99_DEV_MS, baseline=sleeper.baseline(),
                 derived=_p99_bound(PLANT_P99_DEV_MS, run))
    excess = Baseline("the bare sleeper's mean period excess, same run", sleeper.mean_period_excess_ms, "ms")
    check_timing(f"plant {message} |mean period - 20 ms|", abs(m["mean_period_ms"] - PERIOD_MS), unit="ms",
                 requirement=MEAN_PERIOD_TOL_MS, baseline=excess,
                 derived=MEAN_PERIOD_TOL_MS + 2.0 * abs(sleeper.mean_period_excess_ms))
    check_timing(f"plant {message} gaps over 1.5 cycles", m["gaps"], unit="", requirement=0,
                 baseline=_long_stalls(run), derived=2 * run["long_stalls"])


def _answer_stamps_s(run) -> np.ndarray:
    """ASC_TorqueComp's stamps in the plant's log, the start-up left out as in timing.json."""
    log = load_log(run["plant_log"])
    kept = kept_positions(log, STARTUP_S)
    answer_id = MessageCodec(load_database()).frame_id("ASC_TorqueComp")
    return log.timestamps[kept][(log.ids[kept] == answer_id) & ~log.extended[kept]]


def test_the_ecu_answers_on_the_trigger_cycle(run):
    m = run["plant"]["messages"]["ASC_TorqueComp"]
    stamps_s = _answer_stamps_s(run)
    deviation_ms = np.abs(np.diff(stamps_s) * 1e3 - PERIOD_MS)
    assert float(np.percentile(deviation_ms, 99)) == pytest.approx(m["p99_dev_ms"]), "not timing.json's periods"
    stalls = run["stalls_wall_s"]
    touched = periods_touched(stamps_s, stalls, reach_s=(PERIOD_MS + DEADLINE_MARGIN_MS) / 1e3)
    seen = (f"{int(touched.sum())} periods {len(stalls)} stalls of the machine touched (bare sleepers pinned "
            f"to each CPU woken > {DEADLINE_MARGIN_MS:g} ms late, longest "
            f"{max((e - b for b, e in stalls), default=0.0) * 1e3:.3g} ms)")
    if touched.mean() > MAX_TOUCHED_SHARE:
        remainder = (f"with the {seen}: over {MAX_TOUCHED_SHARE:.0%} of them, no stall excuse", m["p99_dev_ms"])
    else:
        remainder = (f"without the {seen}", float(np.percentile(deviation_ms[~touched], 99)))
    check_timing("ASC_TorqueComp in the plant's log, p99 |period - 20 ms|", m["p99_dev_ms"], unit="ms",
                 requirement=ANSWER_P99_DEV_MS, baseline=run["sleeper"].baseline(),
                 derived=_p99_bound(ANSWER_P99_DEV_MS, run), remainder=remainder)


def test_periods_touched_by_a_stall():
    stamps_s = np.array([0.000, 0.020, 0.040, 0.090, 0.095, 0.112, 0.132, 0.152])
    # a 40 ms stall from 0.045 s: the long period, the deadline answer and the trigger's answer
    touched = periods_touched(stamps_s, [(0.045, 0.085)], reach_s=0.025)
    assert touched.tolist() == [False, False, True, True, True, False, False]
    assert not periods_touched(stamps_s, [], reach_s=0.025).any()
    assert merged([(0.05, 0.09), (0.0, 0.01), (0.045, 0.06)]) == [(0.0, 0.01), (0.045, 0.09)]


def test_every_trigger_is_answered_before_the_next(run):
    stalls = _long_stalls(run)
    check_timing("triggers not answered before the next one, ECU's log", run["ecu"]["latency"]["unanswered"],
                 unit="", requirement=0, baseline=stalls, derived=2 * run["long_stalls"])
    check_timing("plant periods without the answer in time", run["timing"]["plant_unanswered"], unit="",
                 requirement=0, baseline=stalls, derived=2 * run["long_stalls"])


@pytest.mark.parametrize("side", ["plant", "ecu"])
def test_trigger_to_answer_latency(run, side):
    # the plant's view: its trigger sent -> the answer received (two udp hops + one ECU step);
    # the ECU's view: trigger received -> answer sent
    lat = run[side]["latency"]
    check_timing(f"trigger -> answer p99, {side}'s log", lat["p99_ms"], unit="ms", requirement=LATENCY_P99_MS,
                 baseline=run["sleeper"].baseline(), derived=_p99_bound(LATENCY_P99_MS, run))
    latest_ms = max(run["sleeper"].lateness_ms)
    check_timing(f"trigger -> answer max, {side}'s log", lat["max_ms"], unit="ms", requirement=ANSWER_WITHIN_MS,
                 baseline=Baseline("a bare 20 ms sleeper's wake-up lateness max, same run", latest_ms, "ms"),
                 derived=ANSWER_WITHIN_MS + 2.0 * latest_ms)
