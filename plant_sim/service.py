"""The plant process: the rest of the car on the bus.

Every 20 ms it reads its sensors, sends the ESC and engine frames, and integrates the plant
over the period with the compensation the ECU answered (zero-order hold, optional actuator
delay).  When the ECU's frame is missing, stale or fails E2E, the engine applies the
demand torque alone and the cycle is counted as a fallback.

Pacing: ``lockstep`` waits (bounded) for the ECU's answer to each cycle and runs as fast as
the two processes can; its frame log (kept by the node's bus, ``antishuffle.bus.node``) is
stamped with the start epoch plus the simulated time of the cycle (``log_clock``).
``realtime`` sends on the wall clock; the compensation takes effect inside the period at
the moment it was received (plus the actuator delay), and the log carries the bus's stamps.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field

import can

from antishuffle.bus import MessageCodec, load_database
from antishuffle.bus.contract import (
    COMPENSATION_MESSAGE,
    NO_REGIME,
    REGIME_NAMES,
    control_period_s,
    regime_of_road_class,
)
from antishuffle.bus.node import LockstepClock
from antishuffle.faults import FaultInjectingBus, FaultSpec
from antishuffle.histogram import LogHistogram
from antishuffle.physics.driveline import slip_ratio
from antishuffle.ratekeeper import Ratekeeper
from antishuffle.runtime import real_time_scheduling
from antishuffle.telemetry.sink import TelemetrySink
from plant_sim.bus_io import EcuFrames, sensor_frames
from plant_sim.plant import Plant
from plant_sim.scenario import Scenario
from plant_sim.sensors import sensor_model
from plant_sim.service_config import ActuatorSection, PacingSection
from plant_sim.trace import Trace, TraceRecorder

log = logging.getLogger(__name__)


@dataclass
class PlantRunStats:
    cycles: int = 0
    answered: int = 0              # cycles whose ASC_TorqueComp arrived in time to act in the period
    answered_late: int = 0         # realtime: arrived after the integration cut-off, acts a period later
    unanswered: int = 0            # no answer: lockstep within answer_timeout_s, realtime within the period
    fallback_cycles: int = 0       # demand torque alone: the ECU's frame missing, stale or bad
    frames_sent: int = 0
    frames_received: int = 0
    rejected_frames: dict = field(default_factory=dict)
    answer_latency_us: LogHistogram = field(default_factory=LogHistogram)
    late_cycles: int = 0           # realtime: the plant's own work overran its period
    # realtime: how far past its deadline each period ended (its work, or a stall while it
    # waited: the rig's schedule slipping, which late_cycles does not count)
    period_end_late_us: LogHistogram = field(default_factory=LogHistogram)
    faults_injected: dict = field(default_factory=dict)   # per --fault: how many frames it acted on
    # simulated start times of the unanswered periods (the first MAX_PERIODS_RECORDED): which
    # of them an injected fault explains (antishuffle.faults.explains_missing_answer)
    unanswered_at_s: list = field(default_factory=list)
    # their twin on the monotonic wall clock: when each such period's frames were sent (the same
    # cap), to set beside what else ran on the machine then (the soak's stall probe)
    unanswered_at_monotonic_s: list = field(default_factory=list)
    # the same for the periods the plant's own work overran (``late_cycles``, the same cap)
    late_at_monotonic_s: list = field(default_factory=list)

    def summary(self) -> dict:
        histograms = ("answer_latency_us", "period_end_late_us")
        return {**{k: v for k, v in self.__dict__.items() if k not in (*histograms, "unanswered_at_s")},
                **{k: getattr(self, k).summary() for k in histograms}}


MAX_PERIODS_RECORDED = 10_000   # fixed memory on a soak run that loses its ECU or overruns throughout


class PlantService:
    """The plant on the bus.  It knows the bus contract only: its period is the DBC's cycle
    time of the sensor frames, and the trace records the ECU's weight set as the road class
    ``ASC_Status`` reports (``REGIME_NAMES``)."""

    def __init__(self, *, scenario: Scenario, pacing: PacingSection, actuator: ActuatorSection,
                 bus: can.BusABC, telemetry: TelemetrySink, seed: int | None = None, noise: bool | None = None,
                 frame_log: can.Listener | None = None, log_clock: LockstepClock | None = None,
                 faults: list[FaultSpec] | None = None,
                 intruder: can.BusABC | None = None, record: bool = True) -> None:
        database = load_database()
        self.scenario = scenario
        self.pacing = pacing
        self.actuator = actuator
        self.plant = Plant(scenario)
        self._bus = (FaultInjectingBus(bus, faults, lambda: self.plant.time_s, intruder=intruder)
                     if faults else bus)
        self._telemetry = telemetry
        self._frame_log = frame_log     # the node's bus writes into it; a deferred log is flushed per period
        self._log_clock = log_clock
        self._codec = MessageCodec(database)
        self._ecu = EcuFrames(database, actuator.ecu_timeout_cycles)
        self._sensors = sensor_model(scenario, seed, noise)
        self.period_s = control_period_s(database)
        self.n_periods, self._per_period = scenario.periods(self.period_s)
        self._recorder = (TraceRecorder(self.plant, REGIME_NAMES, self.n_periods, self._per_period)
                          if record else None)
        self._applied_nm = 0.0
        self._periods_run = 0          # over all loops: the lockstep time base
        self.stats = PlantRunStats()
        self._poll = False

    # -- the loop --------------------------------------------------------------------------
    def run(self, stop: threading.Event, progress=None, loops: int = 1) -> Trace | None:
        """Run the scenario ``loops`` times; the state carries over from one loop to the next
        (a loopable scenario such as ``soak`` returns to its start).  Returns the trace when
        recording (one loop only), else None."""
        if loops > 1 and self._recorder is not None:
            raise ValueError("a looping run does not record a trace: pass record=False")
        for loop in range(loops):
            if loop:
                self._restart_scenario()
            self._run_scenario(stop, progress)
            if stop.is_set():
                break
        if isinstance(self._bus, FaultInjectingBus):
            self.stats.faults_injected = dict(self._bus.injected)
        return None if self._recorder is None else self._recorder.finish(controller="bus")

    def _restart_scenario(self) -> None:
        """The scenario from its start, with the car's state as it is now."""
        plant = Plant(self.scenario)
        plant.state, plant.reference = self.plant.state, self.plant.reference
        self.plant = plant

    def _run_scenario(self, stop: threading.Event, progress) -> None:
        lockstep = self.pacing.mode == "lockstep"
        self._poll = real_time_scheduling()   # wake_early_us: poll only under SCHED_FIFO
        scale = 1.0 if lockstep else self.pacing.time_scale   # wall seconds per simulated second
        rate = None if lockstep else Ratekeeper(self.period_s * scale)
        for k in range(self.n_periods):
            if stop.is_set():
                break
            sim_ns = round(self._periods_run * self.period_s * 1e9)
            self._periods_run += 1
            if self._log_clock is not None:
                self._log_clock.at(sim_ns / 1e9)
            sent_ns = self._send_cycle()
            unanswered, late = self.stats.unanswered, self.stats.late_cycles
            if lockstep:
                first = self._periods_run == 1
                timeout = self.pacing.start_timeout_s if first else self.pacing.answer_timeout_s
                arrival_s = self._await_answer(sent_ns, timeout, stamp_ns=sim_ns)
                command = self._ecu.command(sim_ns)
            else:
                # Wait for the answer at most until half the period is left: the plant must
                # integrate the period and be ready to send on time at the next deadline.
                arrival_s = self._receive_realtime(rate, sent_ns, until_s=0.5 * self.period_s * scale)
                command = self._ecu.command(self._sim_ns(time.monotonic_ns()))
                arrival_s = None if arrival_s is None else arrival_s / scale   # into the period, simulated
            self.stats.fallback_cycles += not command.valid
            new_nm = command.compensation_nm
            status = self._ecu.status()
            regime = regime_of_road_class(status["RoadClass"]) if status else NO_REGIME
            slope = float(status["SlopeEstimate"]) if status else math.nan
            if self._recorder is not None:
                self._recorder.ecu_sample(new_nm, slope, regime)
            switch_at_s = (0.0 if arrival_s is None else arrival_s) + self.actuator.delay_s
            self._advance_period(new_nm, switch_at_s)
            self._publish_truth(new_nm)
            if self._frame_log is not None and hasattr(self._frame_log, "flush"):
                self._frame_log.flush()   # a deferred log: written now, not between two frames
            if rate is not None:
                self._drain_realtime(rate, answered=arrival_s is not None)
            if self.stats.unanswered > unanswered and len(self.stats.unanswered_at_s) < MAX_PERIODS_RECORDED:
                self.stats.unanswered_at_s.append(sim_ns / 1e9)
                self.stats.unanswered_at_monotonic_s.append(sent_ns / 1e9)
            if self.stats.late_cycles > late and len(self.stats.late_at_monotonic_s) < MAX_PERIODS_RECORDED:
                self.stats.late_at_monotonic_s.append(sent_ns / 1e9)
            self.stats.cycles += 1
            if progress is not None:
                progress(self.plant.time_s)

    def _send_cycle(self) -> int:
        reading = self._sensors.read(self.plant.state)
        demand = self.scenario.demand.torque_nm(self.plant.time_s)
        sent_ns = time.monotonic_ns()
        for frame in sensor_frames(self._codec, reading, demand, demand + self._applied_nm):
            if self._bus.send(frame.to_can_message()) is False:  # taken by an injected fault: never on the bus
                continue
            self.stats.frames_sent += 1
        return sent_ns

    def _take(self, msg: can.Message, stamp_ns: int) -> bool:
        self.stats.frames_received += 1
        if msg.is_error_frame or msg.is_remote_frame:
            return False
        accepted = self._ecu.feed(msg.arbitration_id, bytes(msg.data), stamp_ns, msg.dlc, msg.is_extended_id)
        last = self._ecu.monitor.status(COMPENSATION_MESSAGE).last_status
        if msg.arbitration_id == self._ecu.compensation_id and not accepted and last is not None:
            self.stats.rejected_frames[last.name] = self.stats.rejected_frames.get(last.name, 0) + 1
        return accepted

    def _await_answer(self, sent_ns: int, timeout_s: float, stamp_ns: int) -> float | None:
        """Lockstep: frames until the ECU's ASC_TorqueComp for this cycle (or the timeout).
        Returns the answer's offset into the period in simulated time: 0 (no transport delay)."""
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0.0:
            msg = self._bus.recv(timeout=remaining)
            if msg is None:
                continue  # a fault layer may return early to release delayed frames
            if self._take(msg, stamp_ns):
                self.stats.answered += 1
                self.stats.answer_latency_us.add((time.monotonic_ns() - sent_ns) / 1e3)
                return 0.0
        self.stats.unanswered += 1
        return None

    def _receive_realtime(self, rate: Ratekeeper, sent_ns: int, until_s: float) -> float | None:
        """Realtime: frames until ``until_s`` before the period's deadline, or until the
        first valid compensation of this period; returns when (s after sending) it
        arrived, None if it did not."""
        while (remaining := rate.remaining_s - until_s) > 0.0:
            msg = self._bus.recv(timeout=remaining)
            if msg is None:
                continue
            now_ns = time.monotonic_ns()
            if self._take(msg, self._sim_ns(now_ns)):
                arrival_s = (now_ns - sent_ns) / 1e9
                self.stats.answered += 1
                self.stats.answer_latency_us.add(arrival_s * 1e6)
                return arrival_s
        return None

    def _sim_ns(self, wall_ns: int) -> int:
        """A monotonic wall time as simulated time, for the receive monitor (realtime with
        ``time_scale`` != 1)."""
        scale = self.pacing.time_scale
        return wall_ns if scale == 1.0 else round(wall_ns / scale)

    def _drain_realtime(self, rate: Ratekeeper, answered: bool) -> None:
        """Realtime: keep receiving (status frames, a late answer) until the deadline."""
        self.stats.late_cycles += rate.lagging
        early_s = self.pacing.wake_early_us / 1e6 if self._poll else 0.0
        while (remaining := rate.remaining_s) > 0.0:
            # the last early_s before the deadline: poll (timeout 0) instead of sleeping
            msg = self._bus.recv(timeout=remaining - early_s if remaining > early_s else 0.0)
            if msg is not None and self._take(msg, self._sim_ns(time.monotonic_ns())) and not answered:
                answered = True
                self.stats.answered_late += 1
        self.stats.unanswered += not answered
        self.stats.period_end_late_us.add(max(0.0, -rate.remaining_s) * 1e6)
        rate.advance()

    def _advance_period(self, new_nm: float, switch_at_s: float) -> None:
        """Integrate one ECU period: the previous compensation until ``switch_at_s`` into
        the period, the new one after it (zero-order hold of the ECU's command)."""
        h = self.scenario.plant_step_s
        switch_step = min(self._per_period, math.ceil(switch_at_s / h - 1e-9))
        for step in range(self._per_period):
            applied = new_nm if step >= switch_step else self._applied_nm
            if self._recorder is not None:
                self._recorder.plant_row(applied)
            self.plant.step(applied)
        self._applied_nm = new_nm

    def _publish_truth(self, compensation_nm: float) -> None:
        plant = self.plant
        p = self.scenario.params
        state = plant.state
        slip = slip_ratio(state.wheel_speed_rad_s, state.vehicle_speed_m_s, p.wheel_radius_m)
        tyre = self.scenario.roads[plant.road_id].tyre
        demand = self.scenario.demand.torque_nm(plant.time_s)
        self._telemetry.publish_truth(plant.time_s, {
            "engine_speed_rad_s": state.engine_speed_rad_s, "wheel_speed_rad_s": state.wheel_speed_rad_s,
            "shaft_twist_rad": state.shaft_twist_rad, "vehicle_speed_m_s": state.vehicle_speed_m_s,
            "accel_m_s2": plant.acceleration_m_s2(), "road": plant.road_id,
            "true_slope": tyre.slope(slip), "slip_ratio": slip,
            "engine_torque_nm": demand + compensation_nm, "demand_torque_nm": demand,
            "compensation_applied_nm": compensation_nm,
        })
