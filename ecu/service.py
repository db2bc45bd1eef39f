"""The ECU process: a 50 Hz task over the bus, thin around ``AntiShuffleController``.

    wait for the trigger frame (or the deadline / own timer)
    -> inputs.snapshot()   decode + validity only
    -> controller.step()   numerics only
    -> outputs             ASC_TorqueComp every cycle, ASC_Status at its cycle time, telemetry
    -> measure             compute time, RX->TX latency, overruns

Time bases: ``monotonic`` (wall clock; realtime with a deadline) or ``frames`` (one period
per trigger frame: lockstep with a simulator that runs faster or slower than real time).
On stop (SIGINT/SIGTERM set the stop flag) the cycle in progress finishes and one last
ASC_TorqueComp with compensation 0 and Mode OFF is sent.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import can

from antishuffle.bus import AscMode, FaultFlag, load_database
from antishuffle.histogram import LogHistogram
from antishuffle.bus.enums import INPUT_REJECTING_FAULTS
from antishuffle.cycle_stages import CycleStages
from antishuffle.faults import FaultInjectingBus, FaultSpec
from antishuffle.telemetry.sink import TelemetrySink
from ecu.bus_io import INPUT_MESSAGES, InputGate, InputStage, OutputStage
from ecu.calibration.exchange import CalibrationExchange
from ecu.config import EcuSettings
from ecu.controller import MODE_NONE, AntiShuffleController, EcuOutput
from ecu.plausibility import PlausibilityLimits
from ecu.service_config import TaskSection

log = logging.getLogger(__name__)

POLL_S = 0.05  # longest blocking receive: the stop flag is seen within this

# The stages of one cycle, in the order they run (antishuffle.cycle_stages): from the
# trigger frame's reception to the end of the cycle's bookkeeping.
STAGES = ("receive_log", "decode", "monitor", "plausibility", "step", "envelope", "encode", "send",
          "status", "telemetry", "frame_log", "stats")
(S_RX, S_RX_LOGGED, S_DECODED, S_MONITORED, S_PLAUSIBLE, S_STEPPED, S_ENVELOPED, S_ENCODED, S_SENT,
 S_STATUS, S_TELEMETRY, S_LOGGED, S_DONE) = range(len(STAGES) + 1)


@dataclass
class EcuRunStats:
    """Counters and timing of a run, in fixed memory (histograms, not lists): an ECU may
    run for hours."""

    nominal_period_s: float = 0.02
    cycles: int = 0
    timer_cycles: int = 0           # cycles run on the deadline/timer without a trigger frame
    deadline_holds: int = 0         # of those: the trigger was late, the last command was re-sent
    overruns: int = 0
    tx_errors: int = 0
    safe_cycles: int = 0            # cycles with the compensation in its safe state
    frames_received: int = 0
    frames_sent: int = 0
    compute_us: LogHistogram = field(default_factory=LogHistogram)
    rx_tx_latency_us: LogHistogram = field(default_factory=LogHistogram)
    period_ms: LogHistogram = field(default_factory=LogHistogram)
    period_jitter_ms: LogHistogram = field(default_factory=lambda: LogHistogram(low=1e-4))
    stages: CycleStages = field(default_factory=lambda: CycleStages(STAGES))
    last_cycle_start_s: float | None = None

    def cycle_started(self, start_s: float) -> None:
        if self.last_cycle_start_s is not None:
            period_ms = (start_s - self.last_cycle_start_s) * 1e3
            self.period_ms.add(period_ms)
            self.period_jitter_ms.add(abs(period_ms - self.nominal_period_s * 1e3))
        self.last_cycle_start_s = start_s

    def summary(self) -> dict:
        return {"cycles": self.cycles, "timer_cycles": self.timer_cycles,
                "deadline_holds": self.deadline_holds, "overruns": self.overruns,
                "tx_errors": self.tx_errors, "safe_cycles": self.safe_cycles,
                "frames_received": self.frames_received, "frames_sent": self.frames_sent,
                "compute_us": self.compute_us.summary(), "rx_tx_latency_us": self.rx_tx_latency_us.summary(),
                "period_ms": self.period_ms.summary(), "period_jitter_ms": self.period_jitter_ms.summary(),
                "service_cycle": self.stages.summary()}


class EcuService:
    def __init__(self, *, settings: EcuSettings, task: TaskSection, mode: str, bus: can.BusABC,
                 telemetry: TelemetrySink, listen_only: bool = False,
                 frame_log: can.Listener | None = None,
                 plausibility: PlausibilityLimits = PlausibilityLimits(),
                 faults: list[FaultSpec] | None = None,
                 calibration: CalibrationExchange | None = None) -> None:
        database = load_database()
        self.settings = settings
        self.task = task
        self.mode = mode
        self.listen_only = listen_only
        self._bus = FaultInjectingBus(bus, faults, self._t_s) if faults else bus
        self._telemetry = telemetry
        self._frame_log = frame_log
        self._calibration = calibration  # online calibration (ecu/calibration/), or None
        self._period_ns = round(settings.period_s * 1e9)
        self.inputs = InputStage(database, settings.params, task.input_timeout_cycles, plausibility)
        self.outputs = OutputStage(database, settings.period_s)
        self.controller = AntiShuffleController(settings, mode)
        self._gate = InputGate(task.recovery_s)
        self._pending_faults = FaultFlag(0)
        self._last_status_faults = FaultFlag(0)
        self._last_output: tuple[EcuOutput, AscMode, bool] | None = None
        self.stats = EcuRunStats(nominal_period_s=settings.period_s)
        self._t0_ns = time.monotonic_ns()

    # -- the loop --------------------------------------------------------------------------
    def run(self, stop: threading.Event, max_cycles: int | None = None) -> EcuRunStats:
        frames_time = self.task.time_base == "frames"
        margin_ns = round(self.task.deadline_margin_s * 1e9)
        next_deadline_ns = time.monotonic_ns() + self._period_ns + (margin_ns if self.task.trigger == "frame" else 0)
        try:
            while not stop.is_set() and (max_cycles is None or self.stats.cycles < max_cycles):
                if frames_time:
                    timeout_s = POLL_S
                else:
                    timeout_s = min(POLL_S, max(0.0, (next_deadline_ns - time.monotonic_ns()) / 1e9))
                msg = self._bus.recv(timeout=timeout_s)
                rx_ns = time.monotonic_ns()
                if msg is not None:
                    marks = self.stats.stages.marks
                    self.stats.stages.start(rx_ns)
                    self.stats.frames_received += 1
                    if self._frame_log is not None:
                        self._frame_log.on_message_received(msg)
                    marks[S_RX_LOGGED] = time.monotonic_ns()
                    if msg.is_error_frame or msg.is_remote_frame:
                        continue
                    stamp = self._virtual_now_ns() if frames_time else rx_ns
                    triggered = self.inputs.feed(msg.arbitration_id, bytes(msg.data), stamp, msg.dlc,
                                                 msg.is_extended_id)
                    marks[S_DECODED] = time.monotonic_ns()
                    if triggered and self.task.trigger == "frame":
                        self._cycle(monitor_now_ns=stamp, trigger_rx_ns=rx_ns)
                        next_deadline_ns = rx_ns + self._period_ns + margin_ns
                        continue
                if frames_time:
                    continue
                now_ns = time.monotonic_ns()
                if now_ns >= next_deadline_ns:
                    self.stats.timer_cycles += self.task.trigger == "frame"
                    self.stats.stages.start(now_ns)
                    self._cycle(monitor_now_ns=now_ns, trigger_rx_ns=None)
                    # a timer schedule keeps its phase; a frame-trigger deadline restarts
                    next_deadline_ns += self._period_ns
                    if next_deadline_ns < now_ns:
                        next_deadline_ns = now_ns + self._period_ns
        finally:
            self._send_final_frame()
        return self.stats

    def _virtual_now_ns(self) -> int:
        """``frames`` time base: frames belong to the cycle that comes next."""
        return (self.stats.cycles + 1) * self._period_ns

    # -- one cycle -------------------------------------------------------------------------
    def _cycle(self, monitor_now_ns: int, trigger_rx_ns: int | None) -> None:
        start_ns = time.monotonic_ns()
        marks = self.stats.stages.marks
        if self._calibration is not None:
            self._apply_calibration()
        invalid, input_faults = self.inputs.check_inputs(monitor_now_ns)
        monitor_faults = self.inputs.monitor.take_fault_flags()
        marks[S_MONITORED] = time.monotonic_ns()
        snapshot = self.inputs.read_inputs(invalid, input_faults)
        faults = monitor_faults | snapshot.plausibility_faults
        marks[S_PLAUSIBLE] = time.monotonic_ns()
        # A rejected input frame (CRC, counter, DLC, range), an implausible or stuck value, a
        # babbling or foreign node: this cycle's inputs are not used, and the recovery time
        # starts again (fail-silent, like the E2E state machine's INVALID state).
        clean = snapshot.inputs is not None and not faults & INPUT_REJECTING_FAULTS
        late_trigger = trigger_rx_ns is None and self.task.trigger == "frame"
        if late_trigger and clean and self._last_output is not None:
            # The trigger is late but the inputs are still in time: send the last command
            # again, on time, without stepping the controller (its model advances one period
            # per sample); a real timeout makes the next deadline cycle ramp out.
            out, mode, active = self._last_output
            self.stats.deadline_holds += 1
        else:
            usable = self._gate.update(clean, self.settings.period_s)
            out = self.controller.step(snapshot.inputs, inputs_valid=usable)
            marks[S_STEPPED] = time.monotonic_ns()
            mode, active = self._mode(out, usable)
            self._last_output = (out, mode, active)
        if out.numeric_fault:
            faults |= FaultFlag.NUMERIC_FAULT
        if mode in (AscMode.SAFE, AscMode.RAMP_OUT):
            self.stats.safe_cycles += 1
        marks[S_ENVELOPED] = time.monotonic_ns()
        frame = self.outputs.compensation(out.compensation_nm, mode, active)
        marks[S_ENCODED] = time.monotonic_ns()
        if not self.listen_only:
            faults |= self._send(frame)
        tx_ns = marks[S_SENT] = time.monotonic_ns()
        compute_ns = tx_ns - start_ns
        if compute_ns > self._period_ns:
            self.stats.overruns += 1
            faults |= FaultFlag.OVERRUN
        self._pending_faults |= faults
        stats = self.stats
        stats.cycles += 1
        stats.compute_us.add(compute_ns / 1e3)
        if not late_trigger:  # the period of the frame-triggered task is that of its trigger
            stats.cycle_started(start_ns / 1e9)
        latency_us = None
        if trigger_rx_ns is not None:
            latency_us = (tx_ns - trigger_rx_ns) / 1e3
            stats.rx_tx_latency_us.add(latency_us)
        if stats.cycles % self.outputs.status_every == 0:
            self._last_status_faults = self._pending_faults
            status = self.outputs.status(out.regime, out.slope_estimate, self._pending_faults, stats.overruns)
            if not self.listen_only:
                self._send(status)
            self._telemetry.publish_status(self._t_s(), self._status_fields(out))
            self._pending_faults = FaultFlag(0)
            marks[S_STATUS] = time.monotonic_ns()
        self._telemetry.publish_telemetry(self._t_s(), self._telemetry_fields(
            snapshot, out, mode, active, faults, compute_ns / 1e3, latency_us))
        marks[S_TELEMETRY] = time.monotonic_ns()
        marks[S_DONE] = time.monotonic_ns()
        stats.stages.fold()

    def _apply_calibration(self) -> None:
        """Swap in the parameter set the calibration thread validated, whole, before this
        cycle computes anything: a cycle never runs on a mix of old and new values."""
        update = self._calibration.take_update()
        if update is None:
            return
        self.settings = update.settings
        self.controller = self.controller.recalibrated(update.settings)
        self._calibration.applied(update, cycle=self.stats.cycles, t_s=self._t_s())

    def _mode(self, out: EcuOutput, usable: bool) -> tuple[AscMode, bool]:
        moving = out.compensation_nm != 0.0
        if self.mode == MODE_NONE:
            return AscMode.OFF, False
        if self.listen_only:
            return AscMode.PASSIVE, False
        if not usable or out.numeric_fault:
            return (AscMode.RAMP_OUT, True) if moving else (AscMode.SAFE, False)
        return AscMode.ACTIVE, out.active or moving

    def _send(self, frame) -> FaultFlag:
        self.inputs.note_sent(frame.frame_id, frame.data)
        try:
            self._bus.send(frame.to_can_message(), timeout=0.0)
            self.stats.frames_sent += 1
        except can.CanError as exc:
            # A full transmit queue drops this frame: never block the 20 ms task on it.
            self.stats.tx_errors += 1
            log.warning("transmit of %s failed: %s", frame.message_name, exc)
            return FaultFlag.TX_ERROR
        return FaultFlag(0)

    def _send_final_frame(self) -> None:
        if self.listen_only:
            return
        try:
            self._bus.send(self.outputs.compensation(0.0, AscMode.OFF, False).to_can_message(), timeout=0.1)
        except can.CanError as exc:
            log.warning("final ASC_TorqueComp not sent: %s", exc)

    # -- telemetry -------------------------------------------------------------------------
    def _t_s(self) -> float:
        if self.task.time_base == "frames":
            return self.stats.cycles * self.settings.period_s
        return (time.monotonic_ns() - self._t0_ns) / 1e9

    def _telemetry_fields(self, snapshot, out: EcuOutput, mode: AscMode, active: bool, faults: FaultFlag,
                          compute_us: float, latency_us: float | None) -> dict:
        inp = snapshot.inputs
        nan = float("nan")
        x = out.estimated_state
        return {
            "engine_speed_rad_s": inp.engine_speed_rad_s if inp else nan,
            "wheel_speed_rad_s": inp.wheel_speed_rad_s if inp else nan,
            "vehicle_speed_m_s": inp.vehicle_speed_m_s if inp else nan,
            "demand_torque_nm": inp.demand_torque_nm if inp else nan,
            "est_engine_speed_rad_s": x[0], "est_wheel_speed_rad_s": x[1],
            "est_shaft_twist_rad": x[2], "est_vehicle_speed_m_s": x[3],
            "slope_estimate": out.slope_estimate,
            "road_class": out.regime, "regime": out.regime,
            "compensation_nm": out.compensation_nm, "active": active, "mode": mode.name,
            "compute_time_us": compute_us,
            "rx_tx_latency_us": nan if latency_us is None else latency_us,
            "fault_flags": int(faults), "faults": [f.name for f in FaultFlag if f in faults],
            "invalid_inputs": list(snapshot.invalid_messages) + [
                f.name for f in FaultFlag if f in snapshot.plausibility_faults],
        }

    def _status_fields(self, out: EcuOutput) -> dict:
        faults = self._last_status_faults
        return {"road_class": out.regime, "slope_estimate": out.slope_estimate,
                "fault_flags": int(faults), "faults": [f.name for f in FaultFlag if f in faults],
                "overrun_count": self.stats.overruns, "cycles": self.stats.cycles,
                # ASC_Status has no spare signal: the calibration change count is telemetry only
                "calibration_changes": 0 if self._calibration is None else self._calibration.change_count}


__all__ = ["EcuRunStats", "EcuService", "INPUT_MESSAGES"]
