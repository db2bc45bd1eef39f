"""Both services in one process over a real python-can bus: the demo and the in-process tests.

The ECU service runs in a thread, the plant service in the caller's thread; they share no
object but the bus channel, exactly as the two processes would.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from antishuffle.bus.contract import ECU_NODE, ENGINE_NODE
from antishuffle.faults import FaultSpec, faults_for_node
from antishuffle.bus.node import LockstepClock, start_epoch
from antishuffle.service_support import enter_bus, enter_frame_log, enter_node_bus
from antishuffle.telemetry.sink import NullPublisher, TelemetrySink
from plant_sim.trace import Trace
from ecu.config import EcuSettings
from ecu.service import EcuRunStats, EcuService
from ecu.service_config import TaskSection
from plant_sim.scenario import Scenario
from plant_sim.service import PlantRunStats, PlantService
from plant_sim.service_config import ActuatorSection, PacingSection


@dataclass
class BusRun:
    trace: Trace
    plant: PlantRunStats
    ecu: EcuRunStats
    shadow: EcuRunStats | None = None   # the listen-only ECU beside the live one, if any


SHADOW_DRAIN_TIMEOUT_S = 30.0


def _drain(shadow: EcuService, cycles: int, thread: threading.Thread) -> None:
    """Wait until the shadow ECU has run the cycles the live one ran: the plant waits for the
    live ECU's answers only, so under load the listen-only one lags (its frames are queued on
    the bus, none lost) and stopping it at once would cut its run short."""
    deadline = time.monotonic() + SHADOW_DRAIN_TIMEOUT_S
    while shadow.stats.cycles < cycles and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)


def run_over_bus(scenario: Scenario, settings: EcuSettings, controller: str, bus_cfg: dict[str, Any], *,
                 pacing: str = "lockstep", log_path: Path | None = None, seed: int | None = None,
                 noise: bool | None = None, ecu_telemetry: TelemetrySink | None = None,
                 plant_telemetry: TelemetrySink | None = None, faults: list[FaultSpec] | None = None,
                 answer_timeout_s: float = 1.0, progress=None, start_time_s: float | None = None,
                 shadow: str | None = None, shadow_telemetry: TelemetrySink | None = None) -> BusRun:
    """Run ``scenario`` with ``controller`` over a bus.  ``faults`` go to the node that sends
    the message (``antishuffle.faults.faults_for_node``).  The log (``log_path``) is the
    plant's: in lockstep stamped ``start_time_s`` (default: now) plus simulated time, in
    realtime with the bus's stamps.  ``shadow``: a second ECU with that controller on the same
    bus in listen-only mode (shadow mode beside the live one), its telemetry to
    ``shadow_telemetry``."""
    faults = faults or []
    lockstep = pacing == "lockstep"
    task = TaskSection(trigger="frame", time_base="frames" if lockstep else "monotonic")
    stop_ecu = threading.Event()
    stop_plant = threading.Event()
    failure: list[BaseException] = []
    with contextlib.ExitStack() as stack:
        frame_log = enter_frame_log(stack, log_path)
        clock = LockstepClock(start_epoch() if start_time_s is None else start_time_s) if lockstep else None
        ecu_bus = enter_node_bus(stack, bus_cfg)
        plant_bus = enter_node_bus(stack, bus_cfg, frame_log=frame_log, clock=clock)
        intruder = enter_bus(stack, bus_cfg) if any(f.kind == "foreign" for f in faults) else None
        ecu = EcuService(settings=settings, task=task, mode=controller, bus=ecu_bus,
                         telemetry=ecu_telemetry or NullPublisher(), faults=faults_for_node(faults, ECU_NODE))
        ecus = [ecu]
        if shadow is not None:
            ecus.append(EcuService(settings=settings, task=task, mode=shadow, bus=enter_node_bus(stack, bus_cfg),
                                   telemetry=shadow_telemetry or NullPublisher(), listen_only=True))
        plant = PlantService(scenario=scenario, pacing=PacingSection(mode=pacing, answer_timeout_s=answer_timeout_s),
                             actuator=ActuatorSection(),
                             bus=plant_bus, telemetry=plant_telemetry or NullPublisher(),
                             seed=seed, noise=noise, log_clock=clock,
                             faults=faults_for_node(faults, ENGINE_NODE), intruder=intruder)

        def ecu_thread(service: EcuService) -> None:
            try:
                service.run(stop_ecu)
            except BaseException as exc:  # noqa: BLE001 - handed to the caller below
                failure.append(exc)
                stop_plant.set()

        threads = [threading.Thread(target=ecu_thread, args=(service,), name="ecu", daemon=True) for service in ecus]
        for thread in threads:
            thread.start()
        try:
            trace = plant.run(stop_plant, progress=progress)
            if shadow is not None:
                _drain(ecus[1], ecus[0].stats.cycles, threads[1])
        finally:
            stop_ecu.set()
            for thread in threads:
                thread.join(timeout=5.0)
    if failure:
        raise RuntimeError("the ECU service failed") from failure[0]
    trace.controller = controller
    return BusRun(trace=trace, plant=plant.stats, ecu=ecu.stats, shadow=ecus[1].stats if shadow is not None else None)
