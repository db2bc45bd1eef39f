"""The ECU's per-stage cycle figures (antishuffle.cycle_stages): what bench and docs/ read."""

from __future__ import annotations

import pytest

from antishuffle.apps.bus_loop import run_over_bus
from antishuffle.cycle_stages import CycleStages
from ecu.service import STAGES


def test_waiting_stages_are_not_the_cycle():
    stages = CycleStages(("wait", "work"), waiting=("wait",))
    stages.start(0)
    stages.marks[1] = 50_000
    stages.marks[2] = 60_000
    stages.fold()
    s = stages.summary()
    assert s["cycle_us"]["max"] == pytest.approx(10.0) and s["stages_us"]["wait"]["max"] == pytest.approx(50.0)
    with pytest.raises(ValueError):
        CycleStages(("work", "wait"), waiting=("wait",))


def test_skipped_stages_are_not_counted_and_the_slowest_cycles_are_kept():
    stages = CycleStages(("a", "b", "c"), keep_worst=2)
    for cycle, (b_ns, c_ns) in enumerate([(1_000, 3_000), (5_000, 0), (2_000, 4_000)]):
        stages.start(100_000)
        marks = stages.marks
        marks[1] = 100_000 + 10_000                 # a: 10 us every cycle
        marks[2] = marks[1] + b_ns                  # b: 1, 5, 2 us
        if c_ns:                                    # c skipped in the second cycle
            marks[3] = marks[2] + c_ns
        stages.fold()
    s = stages.summary()
    assert s["stages_us"]["a"]["n"] == 3 and s["stages_us"]["b"]["n"] == 3 and s["stages_us"]["c"]["n"] == 2
    assert s["stages_us"]["b"]["max"] == pytest.approx(5.0)
    assert s["cycle_us"]["n"] == 3 and s["cycle_us"]["max"] == pytest.approx(16.0)
    worst = s["worst_cycles"]
    assert [w["cycle_us"] for w in worst] == pytest.approx([16.0, 15.0])    # slowest first
    assert "c" not in worst[1]["stages_us"] and worst[1]["stages_us"]["b"] == pytest.approx(5.0)
    assert s["cpu_us"]["n"] == 3 and s["cpu_us"]["max"] >= 0.0


def test_every_cycle_of_a_bus_run_is_broken_down_by_stage(settings, paper):
    short = paper.__class__(**{**paper.__dict__, "duration_s": 1.0})
    run = run_over_bus(short, settings, "alqt", {"interface": "virtual", "channel": "t-stages"})
    cycles = run.ecu.cycles
    summary = run.ecu.summary()["service_cycle"]
    by_stage = summary["stages_us"]
    assert set(by_stage) == set(STAGES)
    assert cycles == 50 and summary["cycle_us"]["n"] == cycles
    for name in ("decode", "monitor", "plausibility", "step", "encode", "send", "stats"):
        assert by_stage[name]["n"] == cycles, name                  # once per triggered cycle
    assert by_stage["status"]["n"] == cycles // 5                  # ASC_Status every 100 ms
    # the stages of a cycle add up to its wall time (percentiles of parts need not add up;
    # the slowest cycle's own breakdown does)
    # (the wait for the frame, "receive", is not the cycle's work)
    worst = summary["worst_cycles"][0]
    work = {name: us for name, us in worst["stages_us"].items() if name != "receive"}
    assert sum(work.values()) == pytest.approx(worst["cycle_us"], rel=1e-6)
