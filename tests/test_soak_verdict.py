"""The soak's verdict: a functional check (a frame lost, a trigger without its cycle, memory,
an exit code) and an ECU overrun always fail it; an answer that missed its period and a
plant period that overran fail it unless a machine stall the per-CPU probes saw overlaps
that period, and then they are excused, visibly.  The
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


def _attribute(periods_at_s: list[float], stalls: list[dict], needed_s: float = 0.0) -> list[dict]:
    return stall_probe.attribute_periods(periods_at_s, PERIOD_S, stall_probe.mark_machine_stalls(stalls), needed_s)


def _explained(missed_at_s: list[float], stalls: list[dict]) -> list[bool]:
    return [a["stall"] is not None for a in _attribute(missed_at_s, stalls)]


def test_a_stall_overlapping_the_missed_period_explains_it():
    stalls = [_stall(100.010, 60.0)]                       # 100.010 .. 100.070 s
    assert _explained([100.000, 100.020, 100.040, 100.060], stalls) == [True] * 4
    attributed = _attribute([100.040], stalls)
    assert attributed[0]["stall"]["cpu"] == 1 and attributed[0]["stall"]["length_ms"] == 60.0


def test_a_stall_outside_the_period_explains_nothing():
    stalls = [_stall(100.010, 60.0)]
    # a period that ended before the stall began, one that began after it ended
    assert _explained([99.985, 100.071], stalls) == [False, False]


def test_the_longest_overlapping_stall_is_named():
    stalls = [_stall(100.001, 2.0, cpu=0), _stall(100.005, 30.0, cpu=1)]
    assert _attribute([100.000], stalls)[0]["stall"]["cpu"] == 1
    # a late wake-up noted after an exact stall may have begun before it (its window is earlier)
    late_by_s = stall_probe.PROBE_PERIOD_S / 2
    stalls = [_stall(100.001, 2.0, cpu=0), _stall(100.020 + late_by_s, 30.0, cpu=1, kind="wake")]
    assert _attribute([100.000], stalls)[0]["stall"]["cpu"] == 1
    assert _attribute([100.001 + late_by_s], stalls)[0]["stall"]["cpu"] == 1


def test_a_late_wake_up_may_have_begun_one_probe_period_before_it_was_seen():
    """A probe asleep when the CPU was taken notes the stall from the deadline it missed:
    the stall began up to a probe period earlier."""
    seen_at_s = 100.020 + stall_probe.PROBE_PERIOD_S * 0.9
    seen_late = [_stall(seen_at_s, 40.0, kind="wake")]     # noted from seen_at_s on
    assert _explained([100.000], seen_late) == [True]      # the period 100.000 .. 100.020
    exact = [_stall(seen_at_s, 40.0, kind="poll")]
    assert _explained([100.000], exact) == [False]
    # a period that ended before the stall could have begun
    assert _explained([100.000 - stall_probe.PROBE_PERIOD_S * 0.2], seen_late) == [False]


def test_a_stall_explains_a_miss_only_if_it_took_what_the_period_needed():
    """A 2 ms stall cannot hold an answer that normally comes within 1.5 ms past a 20 ms
    period's end: a stall explains the miss only if it overlaps the period by ``needed_s``."""
    needed_s = PERIOD_S - 0.0015
    short = [_stall(100.005, 2.0, services_cpu_ms=0.0)]
    assert _attribute([100.000], short)[0]["stall"] is short[0]
    assert _attribute([100.000], short, needed_s)[0]["stall"] is None
    late_in_it = [_stall(100.005, 40.0)]            # overlaps 15 ms of the period only
    assert _attribute([100.000], late_in_it, needed_s)[0]["stall"] is None
    whole = [_stall(99.999, 40.0)]
    attributed = _attribute([100.000], whole, needed_s)[0]
    assert attributed["stall"] is whole[0] and attributed["overlap_ms"] == pytest.approx(20.0)
    assert attributed["needed_ms"] == pytest.approx(18.5)


def test_the_services_own_work_is_not_a_machine_stall():
    """The probe runs below the ECU and the plant: while they compute on its CPU it is
    stalled too.  A stall during which they used as much CPU time as it lasted explains
    nothing; one whose CPU time could not be read is not theirs."""
    own = _stall(100.005, 30.0, services_cpu_ms=41.0)
    assert not stall_probe.machine_stall(own) and _explained([100.000], [own]) == [False]
    assert _attribute([100.000], [own])[0]["own_work_stall"] is own
    assert stall_probe.machine_stall(_stall(100.005, 30.0, services_cpu_ms=8.0))
    assert stall_probe.machine_stall(_stall(100.005, 30.0, services_cpu_ms=None))
    # the kernel's share of their work (interrupts, switches) is charged to no thread: what is
    # left to the machine must itself be a stall, more than PROBE_STALL_MS
    assert not stall_probe.machine_stall(_stall(100.005, 1.86, services_cpu_ms=1.66))
    assert not stall_probe.machine_stall(_stall(100.005, 30.0, services_cpu_ms=29.0))
    assert stall_probe.machine_stall(_stall(100.005, 30.0, services_cpu_ms=28.9))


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
        "deadline_misses": {"ecu_overruns": 0, "plant_overran_periods": 0, "plant_overran": []},
        "answers": {"missed_period": 0, "missed": []},
        "exit_codes": {"ecu": 0, "plant": 0},
    }
    for key, value in changes.items():
        report[key] = {**report[key], **value}
    return report


def _answers(missed_at_s: list[float], stalls: list[dict], missed: int | None = None) -> dict:
    attributed = _attribute(missed_at_s, stalls)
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
    ({"deadline_misses": {"ecu_overruns": 1}}, "deadlines missed: 1 ECU overruns"),
])
def test_a_functional_failure_or_a_missed_deadline_fails_even_during_a_machine_stall(changes, problem):
    """A stall excuses an answer's lateness, never a lost frame, a trigger without its cycle,
    memory or an exit code (and an ECU overrun keeps its rule: it fails)."""
    answers = _answers([100.000], [_stall(100.010, 60.0)])
    problems, excused = soak.verdict(_report(answers=answers, **changes), 5.0)
    assert problems == [problem]
    assert excused == ["1 answer missed its period, each during a machine stall (1: cpu 1 60.0 ms)"]


def test_plant_periods_that_overran_during_machine_stalls_pass_excused():
    """The plant's own deadline (the rig's, not the ECU's) is a timing figure as a missed
    answer: each overran period within a machine stall is excused, one outside fails."""
    stalls = [_stall(100.010, 60.0, cpu=0)]
    overran = _attribute([100.020, 100.040], stalls)
    report = _report(deadline_misses={"plant_overran_periods": 2, "plant_overran": overran})
    assert soak.verdict(report, 5.0) == (
        [], ["2 plant periods overran, each during a machine stall (1: cpu 0 60.0 ms)"])
    overran = _attribute([100.020, 130.000], stalls)
    report = _report(deadline_misses={"plant_overran_periods": 2, "plant_overran": overran})
    assert soak.verdict(report, 5.0) == (["1 of 2 plant periods overran, not explained by a machine stall"], [])
    # beyond the plant's record: unexplained; the services' own work: unexplained
    report = _report(deadline_misses={"plant_overran_periods": 3,
                                      "plant_overran": _attribute([100.020], stalls)})
    assert soak.verdict(report, 5.0)[0] == ["2 of 3 plant periods overran, not explained by a machine stall"]
    own = [_stall(100.010, 60.0, services_cpu_ms=61.0)]
    report = _report(deadline_misses={"plant_overran_periods": 1,
                                      "plant_overran": _attribute([100.020], own)})
    assert soak.verdict(report, 5.0)[0] == ["1 of 1 plant periods overran, not explained by a machine stall"]


def test_both_kinds_excused_together_and_an_ecu_overrun_still_fails():
    stalls = [_stall(100.010, 60.0, cpu=1)]
    report = _report(answers=_answers([100.000], stalls), deadline_misses={
        "ecu_overruns": 1, "plant_overran_periods": 1,
        "plant_overran": _attribute([100.020], stalls)})
    assert soak.verdict(report, 5.0) == (["deadlines missed: 1 ECU overruns"], [
        "1 plant period overran, each during a machine stall (1: cpu 1 60.0 ms)",
        "1 answer missed its period, each during a machine stall (1: cpu 1 60.0 ms)"])


def test_the_report_names_each_missed_period_and_its_stall_or_none():
    answers = _answers([100.000, 150.000, 170.000], [
        {**_stall(100.010, 60.0, services_cpu_ms=3.5), "cpu_ms_by_service": {"ecu": 0.5, "plant": 3.0}, "steal_ms": 0.0},
        {**_stall(169.990, 190.0, cpu=0, kind="wake", services_cpu_ms=202.0),
         "cpu_ms_by_service": {"ecu": 190.0, "plant": 12.0}, "steal_ms": 0.0}])
    for a, after_start_s in zip(answers["missed"], (10.0, 60.0, 80.0)):
        a["after_start_s"] = after_start_s
    overran = _attribute([100.000], [{**_stall(100.010, 60.0), "steal_ms": 5.0}])
    overran[0]["after_start_s"] = 10.0
    report = {"cycles": 3000, "answers": {**answers, "recorded": 3, "window": "w"},
              "deadline_misses": {"plant_overran_periods": 2, "plant_overran": overran}}
    lines = soak.stall_lines(report)
    assert lines[:3] == ["plant periods overran: 2 of 3000",
                         "  period at   10.000 s: probe stall on cpu 1, 60.0 ms, 10.0 ms of it in the period (poll; "
                         "the ECU's and the plant's CPU time around it 2.0 ms, the CPU's steal time 5.0 ms)",
                         "  1 more not recorded (the plant's cap)"]
    lines = lines[3:]
    assert lines[0] == "missed answers: 3 of 3000 periods (window: w)"
    assert lines[1] == ("  period at   10.000 s: probe stall on cpu 1, 60.0 ms, 10.0 ms of it in the period (poll; "
                        "CPU time around it ecu 0.5 ms, plant 3.0 ms, the CPU's steal time 0.0 ms)")
    assert lines[2] == "  period at   60.000 s: no machine stall overlaps it"
    assert lines[3] == ("  period at   80.000 s: no machine stall overlaps it (the services' own work stalled "
                        "cpu 0 for 190.0 ms: CPU time around it ecu 190.0 ms, plant 12.0 ms)")
    needed = soak.period_lines("t", 1, [{**answers["missed"][1], "needed_ms": 18.5}])
    assert needed[1] == "  period at   60.000 s: no machine stall took 18.5 ms of it"
    assert len(lines) == 4


def test_the_probes_watch_every_cpu_and_stop_with_the_watched_process(tmp_path):
    """The real probes (normal scheduling): one per CPU, each running its periods, all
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


def test_what_a_stall_must_take_is_the_period_less_what_it_normally_needs():
    assert stall_probe.stall_needed_s(0.02, {"p99": 1500.0}) == pytest.approx(0.0185)
    assert stall_probe.stall_needed_s(0.02, {"p99": 1500.0}, work_s=0.001) == pytest.approx(0.0175)
    assert stall_probe.stall_needed_s(0.02, {"p99": None}) == 0.02        # no answer came: the whole period
    assert stall_probe.stall_needed_s(0.02, {"p99": 30_000.0}) == 0.0     # never negative


def test_explained_counts_periods_and_names_each_stall_once():
    stalls = [_stall(100.010, 60.0, cpu=1), _stall(107.990, 65.0, cpu=0)]
    attributed = _attribute([100.000, 100.020, 108.000, 150.000], stalls)
    assert stall_probe.explained(attributed) == (3, 2, "cpu 1 60.0 ms, cpu 0 65.0 ms")
    assert stall_probe.explained([]) == (0, 0, "")


def test_stalls_are_marked_once_and_soak_json_keeps_the_machine_ones_and_long_own_work():
    machine = _stall(100.200, 30.0, services_cpu_ms=2.0)
    own_long = _stall(100.100, 8.0, services_cpu_ms=8.5)
    own_short = _stall(100.000, 1.5, services_cpu_ms=1.4)
    marked = stall_probe.mark_machine_stalls([machine, own_long, own_short])
    assert marked == [own_short, own_long, machine]                       # in time order
    assert [s["machine"] for s in marked] == [False, False, True]
    assert stall_probe.kept_stalls(marked) == {"stalls": [own_long, machine], "own_work_shorter_not_kept": 1}


def test_stalls_that_begin_together_are_attributed_alike():
    """Two CPUs stalled from the same instant (a pause of the whole VM): both stalls are
    considered, and the longer names the miss."""
    stalls = [_stall(100.000, 25.0, cpu=0, services_cpu_ms=0.0), _stall(100.000, 30.0, cpu=1, services_cpu_ms=0.0)]
    assert _attribute([100.000], stalls)[0]["stall"]["cpu"] == 1
