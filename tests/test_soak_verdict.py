"""The soak's verdict: a functional check (a frame lost, a trigger without its cycle, memory,
an exit code) always fails it; an answer that missed its period fails it unless a machine
stall the per-CPU probes saw overlaps that period, and then it is excused, visibly.  The
attribution is a pure function of the plant's missed periods and the probes' stalls."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from antishuffle.apps.bench import soak, stall_probe

PERIOD_S = 0.02


def _stall(start_s: float, length_ms: float, *, cpu: int = 1, kind: str = "poll",
           services_cpu_ms: float | None = 2.0) -> dict:
    return {"cpu": cpu, "kind": kind, "start_s": start_s, "length_ms": length_ms,
            "services_cpu_ms": services_cpu_ms, "services_cpu_over_ms": length_ms + 1.0}


def _explained(missed_at_s: list[float], stalls: list[dict]) -> list[bool]:
    return [a["stall"] is not None for a in stall_probe.attribute_missed_answers(missed_at_s, PERIOD_S, stalls)]


def test_a_stall_overlapping_the_missed_period_explains_it():
    stalls = [_stall(100.010, 60.0)]                       # 100.010 .. 100.070 s
    assert _explained([100.000, 100.020, 100.040, 100.060], stalls) == [True] * 4
    attributed = stall_probe.attribute_missed_answers([100.040], PERIOD_S, stalls)
    assert attributed[0]["stall"]["cpu"] == 1 and attributed[0]["stall"]["length_ms"] == 60.0


def test_a_stall_outside_the_period_explains_nothing():
    stalls = [_stall(100.010, 60.0)]
    # a period that ended before the stall began, one that began after it ended
    assert _explained([99.985, 100.071], stalls) == [False, False]


def test_the_longest_overlapping_stall_is_named():
    stalls = [_stall(100.001, 2.0, cpu=0), _stall(100.005, 30.0, cpu=1)]
    assert stall_probe.attribute_missed_answers([100.000], PERIOD_S, stalls)[0]["stall"]["cpu"] == 1
    # a late wake-up noted after an exact stall may have begun before it (its window is earlier)
    stalls = [_stall(100.001, 2.0, cpu=0), _stall(100.015, 30.0, cpu=1, kind="wake")]
    assert stall_probe.attribute_missed_answers([100.000], PERIOD_S, stalls)[0]["stall"]["cpu"] == 1
    assert stall_probe.attribute_missed_answers([99.977], PERIOD_S, stalls)[0]["stall"]["cpu"] == 1


def test_a_late_wake_up_may_have_begun_one_probe_period_before_it_was_seen():
    """A probe asleep when the CPU was taken notes the stall from the deadline it missed:
    the stall began up to a probe period earlier."""
    seen_late = [_stall(100.030, 40.0, kind="wake")]      # noted 100.030 .. 100.070
    assert _explained([100.000], seen_late) == [True]      # the period 100.000 .. 100.020
    exact = [_stall(100.030, 40.0, kind="poll")]
    assert _explained([100.000], exact) == [False]
    assert _explained([99.985], seen_late) == [False]      # ended before the stall could have begun


def test_the_services_own_work_is_not_a_machine_stall():
    """The probe runs below the ECU and the plant: while they compute on its CPU it is
    stalled too.  A stall during which they used as much CPU time as it lasted explains
    nothing; one whose CPU time could not be read is not theirs."""
    own = _stall(100.005, 30.0, services_cpu_ms=41.0)
    assert not stall_probe.machine_stall(own) and _explained([100.000], [own]) == [False]
    assert stall_probe.attribute_missed_answers([100.000], PERIOD_S, [own])[0]["own_work_stall"] is own
    assert stall_probe.machine_stall(_stall(100.005, 30.0, services_cpu_ms=8.0))
    assert stall_probe.machine_stall(_stall(100.005, 30.0, services_cpu_ms=None))


def test_time_the_hypervisor_took_is_not_the_services_work():
    """A vCPU frozen while the ECU ran on it: a kernel that charges the stolen time to the
    running task shows the ECU busy throughout; the CPU's steal time says it was not."""
    frozen = {**_stall(100.005, 30.0, services_cpu_ms=36.0), "steal_ms": 30.0}
    assert stall_probe.machine_stall(frozen) and _explained([100.000], [frozen]) == [True]
    assert not stall_probe.machine_stall({**frozen, "steal_ms": 0.0})


def test_every_cpu_stalled_at_once_is_more_than_the_services_could_have_done():
    """A pause of the whole VM stalls each CPU's probe and charges its time to whatever ran,
    the ECU included: the services' CPU time around it is then less than the CPUs lost."""
    cpu0 = {**_stall(100.000, 62.0, cpu=0, kind="wake", services_cpu_ms=70.0), "steal_ms": 0.0}
    cpu1 = {**_stall(100.015, 44.0, cpu=1, services_cpu_ms=70.0), "steal_ms": 0.0}
    assert not stall_probe.machine_stall(cpu0) and stall_probe.machine_stall(cpu0, [cpu0, cpu1])
    assert _explained([100.020], [cpu0, cpu1]) == [True]
    # the services busy on both CPUs (as much CPU time as both lost): their own work
    busy = [{**cpu0, "services_cpu_ms": 110.0}, {**cpu1, "services_cpu_ms": 110.0}]
    assert _explained([100.020], busy) == [False]
    # only the part of the other CPU's stall that overlaps this one counts
    long_other = {**cpu1, "start_s": 99.7, "length_ms": 400.0}
    assert stall_probe.machine_stall(cpu0, [cpu0, long_other]) and not stall_probe.machine_stall(
        {**cpu0, "services_cpu_ms": 130.0}, [cpu0, long_other])
    # a stall on the other CPU at another time adds nothing
    later = {**cpu1, "start_s": 100.2}
    assert not stall_probe.machine_stall(cpu0, [cpu0, later])


def test_no_stall_at_all_explains_nothing():
    assert _explained([100.0, 200.0], []) == [False, False]


def _report(**changes) -> dict:
    report = {
        "cycles": 3000, "rss_growth_mb": {"ecu": 0.01, "plant": 0.0},
        "frames": {"plant_sent": 9000, "ecu_received": 9000, "inputs_lost": 0, "ecu_transmit_errors": 0},
        "triggers": {"plant_cycles": 3000, "ecu_trigger_cycles": 3000, "not_run": 0},
        "deadline_misses": {"ecu_overruns": 0, "plant_overran_periods": 0},
        "answers": {"missed_period": 0, "missed": []},
        "exit_codes": {"ecu": 0, "plant": 0},
    }
    for key, value in changes.items():
        report[key] = {**report[key], **value}
    return report


def _answers(missed_at_s: list[float], stalls: list[dict], missed: int | None = None) -> dict:
    attributed = stall_probe.attribute_missed_answers(missed_at_s, PERIOD_S, stalls)
    return {"missed_period": len(missed_at_s) if missed is None else missed, "missed": attributed}


def test_a_clean_soak_passes_with_nothing_excused():
    assert soak.verdict(_report(), 5.0) == ([], [])


def test_missed_answers_all_during_machine_stalls_pass_excused_with_the_count_and_the_stalls():
    answers = _answers([100.000, 100.020, 108.000], [_stall(100.010, 60.0, cpu=1), _stall(107.990, 65.0, cpu=0)])
    problems, excused = soak.verdict(_report(answers=answers), 5.0)
    assert problems == []
    assert excused == ["3 answers missed their period, each during a machine stall (2: cpu 1 60.0 ms, cpu 0 65.0 ms)"]


def test_a_missed_answer_no_stall_explains_fails():
    answers = _answers([100.000, 100.020, 150.000], [_stall(100.010, 60.0)])
    problems, excused = soak.verdict(_report(answers=answers), 5.0)
    assert problems == ["1 of 3 answers missed their period, not explained by a machine stall"] and excused == []


def test_missed_answers_beyond_the_plants_record_are_unexplained():
    answers = _answers([100.000], [_stall(100.010, 60.0)], missed=2)
    assert soak.verdict(_report(answers=answers), 5.0)[0] == [
        "1 of 2 answers missed their period, not explained by a machine stall"]


@pytest.mark.parametrize("changes, problem", [
    ({"frames": {"inputs_lost": 2, "ecu_received": 8998}}, "2 input frames lost (plant sent 9000, ECU received 8998)"),
    ({"frames": {"ecu_transmit_errors": 1}}, "1 ECU frames not sent (transmit errors)"),
    ({"triggers": {"ecu_trigger_cycles": 2999, "not_run": 1}},
     "the ECU ran 2999 trigger cycles for the plant's 3000 periods"),
    ({"rss_growth_mb": {"ecu": 6.0}}, "memory grew by {'ecu': 6.0, 'plant': 0.0} MB (bound 5.0 MB)"),
    ({"exit_codes": {"plant": 1}}, "exit codes {'ecu': 0, 'plant': 1}"),
    ({"deadline_misses": {"ecu_overruns": 1}}, "deadlines missed"),
])
def test_a_functional_failure_or_a_missed_deadline_fails_even_during_a_machine_stall(changes, problem):
    """A stall excuses an answer's lateness, never a lost frame, a trigger without its cycle,
    memory or an exit code (and an overrun keeps its rule: it fails)."""
    answers = _answers([100.000], [_stall(100.010, 60.0)])
    problems, excused = soak.verdict(_report(answers=answers, **changes), 5.0)
    assert problems == [problem]
    assert excused == ["1 answer missed its period, each during a machine stall (1: cpu 1 60.0 ms)"]


def test_the_report_names_each_missed_period_and_its_stall_or_none():
    answers = _answers([100.000, 150.000, 170.000], [
        {**_stall(100.010, 60.0, services_cpu_ms=3.5), "cpu_ms_by_service": {"ecu": 0.5, "plant": 3.0}, "steal_ms": 0.0},
        {**_stall(169.990, 190.0, cpu=0, kind="wake", services_cpu_ms=202.0),
         "cpu_ms_by_service": {"ecu": 190.0, "plant": 12.0}, "steal_ms": 0.0}])
    for a, after_start_s in zip(answers["missed"], (10.0, 60.0, 80.0)):
        a["after_start_s"] = after_start_s
    report = {"cycles": 3000, "answers": {**answers, "recorded": 3, "window": "w"}}
    lines = soak.missed_answer_lines(report)
    assert lines[0] == "missed answers: 3 of 3000 periods (window: w)"
    assert lines[1] == ("  period at   10.000 s: probe stall on cpu 1, 60.0 ms (poll; CPU time around it ecu 0.5 ms, "
                        "plant 3.0 ms, the CPU's steal time 0.0 ms)")
    assert lines[2] == "  period at   60.000 s: no machine stall overlaps it"
    assert lines[3] == ("  period at   80.000 s: no machine stall overlaps it (the services' own work stalled cpu 0 "
                        "for 190.0 ms: CPU time around it ecu 190.0 ms, plant 12.0 ms)")


def test_the_probes_watch_every_cpu_and_stop_with_the_watched_process(tmp_path):
    """The real probes (normal scheduling): one per CPU, each running its 20 ms periods, all
    stopped when the watched process exits, long before their duration."""
    watched = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.5)"])
    started = time.monotonic()
    probes = stall_probe.start_probes(tmp_path, {"plant": watched.pid}, duration_s=60.0, priority=0)
    watched.wait()
    merged = stall_probe.finish_probes(probes, timeout_s=30.0)
    assert time.monotonic() - started < 30.0
    assert sorted(merged["periods_by_cpu"]) == sorted(str(c) for c in os.sched_getaffinity(0))
    assert all(n > 0 for n in merged["periods_by_cpu"].values()), merged["periods_by_cpu"]
    assert all(s["cpu"] in os.sched_getaffinity(0) for s in merged["stalls"])
