"""The plant's realtime schedule as it reports it: ``late_cycles`` counts the periods its own
work overran; ``period_end_late_us`` how late every period ended, whatever held it (a stall
while it waited for frames slips the rig's schedule without being its own work)."""

from __future__ import annotations

import contextlib
import threading
import time

from antishuffle.service_support import enter_bus
from antishuffle.telemetry.sink import NullPublisher
from plant_sim.service import PlantService
from plant_sim.service_config import ActuatorSection, PacingSection

STALL_S = 0.06       # three periods
STALLED_CALL = 40    # a receive in the middle of the run


class _StallOnceBus:
    """A bus whose one receive call holds the caller for STALL_S first, as a frozen CPU would."""

    def __init__(self, bus) -> None:
        self._bus = bus
        self.calls = 0

    def recv(self, timeout=None):
        self.calls += 1
        if self.calls == STALLED_CALL:
            time.sleep(STALL_S)
        return self._bus.recv(timeout=timeout)

    def __getattr__(self, name):
        return getattr(self._bus, name)


def _run(paper, bus_wrapper=None) -> PlantService:
    short = paper.__class__(**{**paper.__dict__, "duration_s": 1.0})
    with contextlib.ExitStack() as stack:
        bus = enter_bus(stack, {"interface": "virtual", "channel": f"t-plant-schedule-{bus_wrapper is not None}"})
        plant = PlantService(scenario=short, pacing=PacingSection(mode="realtime"), actuator=ActuatorSection(),
                             bus=bus if bus_wrapper is None else bus_wrapper(bus), telemetry=NullPublisher())
        plant.run(threading.Event())
    return plant


def test_every_realtime_period_reports_how_late_it_ended(paper):
    plant = _run(paper)
    stats = plant.stats.summary()
    assert stats["cycles"] == 50
    assert stats["period_end_late_us"]["n"] == 50 and stats["period_end_late_us"]["max"] >= 0.0


def test_a_stall_while_the_plant_waits_shows_in_its_schedule_not_as_its_own_overrun(paper):
    wrapped = []
    plant = _run(paper, lambda bus: wrapped.append(_StallOnceBus(bus)) or wrapped[-1])
    assert wrapped[0].calls >= STALLED_CALL
    stats = plant.stats.summary()
    assert stats["cycles"] == 50 and stats["period_end_late_us"]["n"] == 50
    # the period that waited through the stall ended about a stall late (less what was left
    # of its period when the stall began)
    assert stats["period_end_late_us"]["max"] >= (STALL_S - 0.02) * 1e6
    assert stats["late_cycles"] == len(stats["late_at_monotonic_s"])
