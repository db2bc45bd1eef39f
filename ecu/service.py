"""The ECU process: a 50 Hz task over the bus, thin around ``AntiShuffleController``.

    wait for the trigger frame (or the deadline / own timer)
    -> inputs.snapshot()   decode + validity only
    -> controller.step()   numerics only
    -> outputs             ASC_TorqueComp every cycle, ASC_Status at its cycle time, telemetry
    -> measure             compute time, RX->TX latency, overruns

Time bases: ``monotonic`` (wall clock; realtime with a deadline) or ``frames`` (one period
per trigger frame: lockstep with a simulator that runs faster or slower than real time).
Every ASC_TorqueComp passes the output envelope last (ecu/envelope.py): normal, deadline,
safe-state and the frames of the stop.  On stop (SIGTERM, SIGINT, SIGHUP or SIGQUIT set the
stop flag) the cycle in progress finishes, the compensation ramps out at the safe state's
rate, one frame per period, and one last ASC_TorqueComp with compensation 0 and Mode OFF is
sent.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from dataclasses import dataclass, field

import can

from antishuffle.bus import AscMode, FaultFlag, load_database
from antishuffle.histogram import LogHistogram
from antishuffle.runtime import real_time_scheduling
from antishuffle.bus.enums import INPUT_REJECTING_FAULTS
from antishuffle.cycle_stages import CycleStages
from antishuffle.faults import FaultInjectingBus, FaultSpec
from antishuffle.telemetry.sink import NullPublisher, TelemetrySink
from ecu.bus_io import INPUT_MESSAGES, InputGate, InputStage, OutputStage
from ecu.calibration.exchange import CalibrationExchange
from ecu.config import EcuSettings
from ecu.controller import MODE_NONE, AntiShuffleController, EcuOutput
from ecu.envelope import OutputEnvelope, TorqueEnvelope
from ecu.plausibility import PlausibilityLimits
from ecu.service_config import TaskSection

log = logging.getLogger(__name__)

POLL_S = 0.05  # longest blocking receive: the stop flag is seen within this

# The stages of one cycle, in the order they run (antishuffle.cycle_stages): from the
# trigger frame's reception (the bus's receive time stamp: "receive" is the time until this
# process had the frame in hand, its wake-up included) to the end of the cycle's bookkeeping.
STAGES = ("receive", "decode", "monitor", "plausibility", "step", "envelope", "encode", "send",
          "status", "telemetry", "frame_log", "gc", "twin", "stats")
(S_WIRE, S_RX, S_DECODED, S_MONITORED, S_PLAUSIBLE, S_STEPPED, S_ENVELOPED, S_ENCODED, S_SENT,
 S_STATUS, S_TELEMETRY, S_FRAME_LOG, S_GC, S_TWIN, S_DONE) = range(len(STAGES) + 1)
GC_YOUNG_OBJECTS = 700   # the collector's own default threshold for its youngest generation
NO_FAULT = FaultFlag(0)
PREWARM_MAX_PERIOD_FRACTION = 10   # the twin may take at most a tenth of the period
OUTLIER_US = 2000.0                # a cycle or a control step beyond this is counted as an outlier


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
    gc_runs: int = 0                # collections run at the end of a cycle
    triggers_polled: int = 0        # wake_early_us: triggers that found the task awake, polling
    prewarm_skips: int = 0          # prewarm: cycles without the twin (it took too long)
    stop_ramp_frames: int = 0       # ramp-out frames sent on stop, before the final frame
    status_on_fault: int = 0        # ASC_Status sent out of its cycle: a fault had appeared
    frames_received: int = 0
    frames_sent: int = 0
    unreadable_frames: int = 0      # datagrams on the bus that were no CAN frame (dropped, bus.node)
    compute_us: LogHistogram = field(default_factory=LogHistogram)
    rx_tx_latency_us: LogHistogram = field(default_factory=LogHistogram)
    period_ms: LogHistogram = field(default_factory=LogHistogram)
    period_jitter_ms: LogHistogram = field(default_factory=lambda: LogHistogram(low=1e-4))
    stages: CycleStages = field(default_factory=lambda: CycleStages(STAGES, waiting=("receive",)))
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
                "tx_errors": self.tx_errors, "safe_cycles": self.safe_cycles, "gc_runs": self.gc_runs,
                "triggers_polled": self.triggers_polled, "prewarm_skips": self.prewarm_skips,
                "stop_ramp_frames": self.stop_ramp_frames, "status_on_fault": self.status_on_fault,
                "frames_received": self.frames_received, "frames_sent": self.frames_sent,
                "unreadable_frames": self.unreadable_frames,
                "compute_us": self.compute_us.summary(), "rx_tx_latency_us": self.rx_tx_latency_us.summary(),
                "period_ms": self.period_ms.summary(), "period_jitter_ms": self.period_jitter_ms.summary(),
                "service_cycle": self.stages.summary(),
                # cycles and control steps beyond OUTLIER_US (the soak's criterion)
                "outliers": {"limit_us": OUTLIER_US, "cycles": self.stages.cycle_us.count_above(OUTLIER_US),
                             "steps": self.stages.stage_us["step"].count_above(OUTLIER_US)}}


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
        self._telemetry_on = not isinstance(telemetry, NullPublisher)   # else no fields are built
        self._frame_log = frame_log   # the node's bus writes into it; flushed after each cycle
        self._calibration = calibration  # online calibration (ecu/calibration/), or None
        self._period_ns = round(settings.period_s * 1e9)
        # realtime slower than real time (task.time_scale): the schedule runs on the wall
        # clock stretched by the scale; the receive monitor and telemetry see simulated time
        self._scale = task.time_scale if task.time_base == "monotonic" else 1.0
        self._wall_period_ns = round(self._period_ns * self._scale)
        self.inputs = InputStage(database, settings.params, task.input_timeout_cycles, plausibility,
                                 shadow=listen_only,
                                 rejected_trigger_starts_cycle=task.time_base == "frames" and task.trigger == "frame")
        self.outputs = OutputStage(database, settings.period_s)
        self.controller = AntiShuffleController(settings, mode)
        # the last stage before the bus: every ASC_TorqueComp, whatever produced it
        self._output = OutputEnvelope(TorqueEnvelope.of(settings.envelope), settings.period_s)
        self._gate = InputGate(task.recovery_s)
        self._pending_faults = NO_FAULT
        self._last_status_faults = NO_FAULT
        self._last_output: tuple[EcuOutput, bool] | None = None   # (output, safe state)
        self.stats = EcuRunStats(nominal_period_s=settings.period_s * self._scale)
        self._t0_ns = time.monotonic_ns()
        self._plausibility_limits = plausibility
        # prewarm: the frames fed since the last cycle, and that cycle's arguments, for the twin
        self._twin: EcuService | None = None
        # (no twin in the frames time base: there is no wall-clock wait before a trigger to run it in)
        prewarm = task.prewarm and task.time_base != "frames"
        self._fed: list[tuple] | None = [] if prewarm else None
        self._twin_pending: tuple[list[tuple], tuple[int, int | None]] | None = None
        self._twin_since = 1     # the (1-based) cycle the current twin repeated first
        self._prewarm_ns = 0     # how long the twin took: the slowest recent run (the wake's reserve)
        self._prewarm_mean_ns = 0   # its running mean (whether the twin is worth running at all)
        if prewarm:     # built now: constructing it inside the loop would cost a cycle ~5 ms
            self._twin = self._make_twin()

    # -- the loop --------------------------------------------------------------------------
    def run(self, stop: threading.Event, max_cycles: int | None = None) -> EcuRunStats:
        frames_time = self.task.time_base == "frames"
        margin_ns = round(self.task.deadline_margin_s * 1e9 * self._scale)
        next_deadline_ns = time.monotonic_ns() + self._wall_period_ns + (margin_ns if self.task.trigger == "frame" else 0)
        stats = self.stats
        clock = time.monotonic_ns
        cpu_clock = time.thread_time_ns
        frame_trigger = self.task.trigger == "frame"
        # Waking early: ``due_ns`` is when the next cycle should start (the trigger's expected
        # arrival, or the timer deadline).  At ``wake_ns`` = due - wake_early_us - the time the
        # twin takes (prewarm) the loop stops sleeping, runs the twin and polls the bus until
        # the cycle starts, at most until due + wake_early_us; then it sleeps again.
        early_ns = 0 if frames_time else self.task.wake_early_us * 1000
        # Polling only under real-time scheduling: under a fair scheduler the spin would spend
        # the task's share and get it preempted later; there it runs the twin and sleeps again.
        poll = early_ns > 0 and real_time_scheduling()
        wake_ns = spin_until_ns = due_ns = 0
        if early_ns:
            due_ns = next_deadline_ns - (margin_ns if frame_trigger else 0)
            wake_ns = due_ns - early_ns
        fed = self._fed
        # The cyclic collector runs at the end of a cycle (_collect_garbage), never inside one.
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            while not stop.is_set() and (max_cycles is None or stats.cycles < max_cycles):
                if frames_time:
                    timeout_s = POLL_S
                else:
                    now_ns = clock()
                    if wake_ns and now_ns >= wake_ns:
                        wake_ns = 0
                        if fed is not None:
                            self._prewarm()
                        spin_until_ns = due_ns + early_ns if poll else 0
                    if spin_until_ns > now_ns:
                        timeout_s = 0.0
                    else:
                        until_ns = min(next_deadline_ns, wake_ns) if wake_ns else next_deadline_ns
                        timeout_s = min(POLL_S, max(0.0, (until_ns - now_ns) / 1e9))
                msg = self._bus.recv(timeout=timeout_s)
                rx_ns = clock()
                if msg is not None:
                    stats.frames_received += 1
                    if msg.is_error_frame or msg.is_remote_frame:
                        continue
                    stamp = self._virtual_now_ns() if frames_time else self._sim_ns(rx_ns)
                    triggered = self.inputs.feed(msg.arbitration_id, msg.data, stamp, msg.dlc,
                                                 msg.is_extended_id)
                    if fed is not None:
                        fed.append((msg.arbitration_id, bytes(msg.data), stamp, msg.dlc, msg.is_extended_id))
                    if triggered and frame_trigger:
                        stats.triggers_polled += timeout_s == 0.0
                        wire_ns = rx_ns
                        if msg.timestamp and not frames_time:   # the bus's receive time, wall clock
                            wire_ns = min(rx_ns, round(msg.timestamp * 1e9) - time.time_ns() + clock())
                        stats.stages.start(wire_ns, cpu_clock())   # (the CPU clock from here on)
                        marks = stats.stages.marks
                        marks[S_RX] = rx_ns
                        marks[S_DECODED] = clock()
                        self._cycle(monitor_now_ns=stamp, trigger_rx_ns=rx_ns)
                        next_deadline_ns = rx_ns + self._wall_period_ns + margin_ns
                        if early_ns:
                            # follow the sender's schedule: from the earliest arrivals (a late
                            # one was delayed on its way), anew after one outside the window
                            late = not due_ns or rx_ns > due_ns + early_ns
                            due_ns = (rx_ns if late else min(rx_ns, due_ns)) + self._wall_period_ns
                            wake_ns, spin_until_ns = due_ns - early_ns - self._prewarm_ns, 0
                        continue
                if frames_time:
                    continue
                now_ns = clock()
                if now_ns >= next_deadline_ns:
                    stats.timer_cycles += frame_trigger
                    stats.stages.start(now_ns, cpu_clock())
                    self._cycle(monitor_now_ns=self._sim_ns(now_ns), trigger_rx_ns=None)
                    # a timer schedule keeps its phase; a frame-trigger deadline restarts
                    next_deadline_ns += self._wall_period_ns
                    if next_deadline_ns < now_ns:
                        next_deadline_ns = now_ns + self._wall_period_ns
                    if early_ns:
                        # a timer cycle starts at its deadline; a late trigger's next chance is
                        # one period on
                        due_ns = next_deadline_ns - (margin_ns if frame_trigger else 0)
                        wake_ns, spin_until_ns = due_ns - early_ns - self._prewarm_ns, 0
        finally:
            if gc_was_enabled:
                gc.enable()
            self._send_final_frame()
            self._flush_frame_log()
            stats.unreadable_frames = getattr(self._bus, "unreadable_frames", 0)
        return self.stats

    def _prewarm(self) -> None:
        """Run the last cycle again on a twin of this service (same code, its own state, a
        bus that sends nothing) fed the frames that cycle saw: the code and constants of the
        cycle due next are then in the CPU caches.  On a host whose other jobs evict them
        within milliseconds, a cold cycle costs several times a warm one (docs/performance.md).

        The twin sees every cycle, in order: one it could not run before the next trigger
        (the trigger came first) it runs after that cycle's frame is sent (_catch_up_twin).
        So it stays in lockstep, one cycle behind, and repeats each cycle bit for bit."""
        if self._twin_pending is None:
            return
        if self._twin_too_slow():
            # a machine this slow (an emulated guest) would spend its period twice: drop the
            # twin; a new one is tried once the mean has decayed (_catch_up_twin)
            self._twin = self._twin_pending = None
            self.stats.prewarm_skips += 1
            return
        self._run_twin()

    def _twin_too_slow(self) -> bool:
        return self._prewarm_mean_ns > self._period_ns // PREWARM_MAX_PERIOD_FRACTION

    def _run_twin(self) -> None:
        twin = self._twin
        frames, (monitor_now_ns, trigger_rx_ns) = self._twin_pending
        self._twin_pending = None
        cpu0_ns = time.thread_time_ns()
        for frame in frames:
            twin.inputs.feed(*frame)
        twin.stats.stages.start(time.monotonic_ns(), cpu0_ns)
        twin._cycle(monitor_now_ns, trigger_rx_ns)
        # the time to reserve before the next wake: the slowest recent run, forgotten slowly
        # (its CPU time: a preemption meanwhile says nothing about the twin's own cost)
        took_ns = time.thread_time_ns() - cpu0_ns
        if twin.stats.cycles > 1:   # a new twin's first cycle runs its first calls: not its cost
            self._prewarm_ns = max(took_ns + took_ns // 4, int(self._prewarm_ns * 0.98))
            self._prewarm_mean_ns += (took_ns - self._prewarm_mean_ns) // 10

    def _catch_up_twin(self, monitor_now_ns: int, trigger_rx_ns: int | None) -> None:
        """End of a cycle: the twin runs the previous cycle if it has not yet (on the settings
        of then), takes a recalibration this cycle applied, and this cycle's frames wait for
        it.  A twin dropped as too slow is built anew once its mean cost is forgotten."""
        twin = self._twin
        if twin is None:
            self._prewarm_mean_ns = self._prewarm_mean_ns * 49 // 50   # forgotten, cycle by cycle
            if not self._twin_too_slow():
                twin = self._twin = self._make_twin()                 # starts with this cycle's frames
                self._twin_since = self.stats.cycles
                self._prewarm_ns = self._prewarm_mean_ns
        else:
            if self._twin_pending is not None:
                self._run_twin()
            if twin.settings is not self.settings:   # recalibrated at this cycle's start: so is the twin
                twin._recalibrate(self.settings)
        if twin is not None:
            self._twin_pending = (list(self._fed), (monitor_now_ns, trigger_rx_ns))
        self._fed.clear()

    def _make_twin(self) -> EcuService:
        task = self.task.model_copy(update={"wake_early_us": 0, "prewarm": False})
        return EcuService(settings=self.settings, task=task, mode=self.mode, bus=_SilentBus(),
                          telemetry=NullPublisher(), plausibility=self._plausibility_limits)

    def _sim_ns(self, wall_ns: int) -> int:
        """A monotonic wall time as simulated time (the same unless ``time_scale`` != 1)."""
        return wall_ns if self._scale == 1.0 else round(wall_ns / self._scale)

    def _virtual_now_ns(self) -> int:
        """``frames`` time base: frames belong to the cycle that comes next."""
        return (self.stats.cycles + 1) * self._period_ns

    # -- one cycle -------------------------------------------------------------------------
    def _cycle(self, monitor_now_ns: int, trigger_rx_ns: int | None) -> None:
        """Inputs -> step -> ASC_TorqueComp sent; then, off the critical path, ASC_Status,
        telemetry, the frame log, the collector and the statistics."""
        clock = time.monotonic_ns
        start_ns = clock()
        stats = self.stats
        marks = stats.stages.marks
        if self._calibration is not None:
            self._apply_calibration()
        invalid, input_faults = self.inputs.check_inputs(monitor_now_ns)
        monitor_faults = self.inputs.monitor.take_fault_flags()
        marks[S_MONITORED] = clock()
        snapshot = self.inputs.read_inputs(invalid, input_faults)
        faults = monitor_faults | snapshot.plausibility_faults
        marks[S_PLAUSIBLE] = clock()
        # A rejected input frame (CRC, counter, DLC, range), an implausible or stuck value, a
        # babbling or foreign node: this cycle's inputs are not used, and the recovery time
        # starts again (fail-silent, like the E2E state machine's INVALID state).
        clean = snapshot.inputs is not None and not faults & INPUT_REJECTING_FAULTS
        late_trigger = trigger_rx_ns is None and self.task.trigger == "frame"
        if late_trigger and clean and self._last_output is not None:
            # The trigger is late but the inputs are still in time: send the last command
            # again, on time, without stepping the controller (its model advances one period
            # per sample); a real timeout makes the next deadline cycle ramp out.
            out, safe = self._last_output
            stats.deadline_holds += 1
        else:
            usable = self._gate.update(clean, self.settings.period_s)
            out = self.controller.step(snapshot.inputs, inputs_valid=usable)
            marks[S_STEPPED] = clock()
            safe = not usable or out.numeric_fault
            self._last_output = (out, safe)
        torque_nm = self._output.apply(out.compensation_nm, ramping_out=safe)
        mode, active = self._mode(out, torque_nm, safe)
        if out.numeric_fault:
            faults |= FaultFlag.NUMERIC_FAULT
        if mode is AscMode.SAFE or mode is AscMode.RAMP_OUT:
            stats.safe_cycles += 1
        marks[S_ENVELOPED] = clock()
        frame = self.outputs.compensation(torque_nm, mode, active)
        marks[S_ENCODED] = clock()
        if not self.listen_only:
            faults |= self._send(frame)
        tx_ns = marks[S_SENT] = clock()
        # -- the command is on the bus: the rest of the cycle only reports ----------------
        compute_ns = tx_ns - start_ns
        if compute_ns > self._wall_period_ns:
            stats.overruns += 1
            if self.task.time_base != "frames":
                # lockstep: the simulator waits for the answer, no deadline was missed (the
                # count still shows the host's slowness)
                faults |= FaultFlag.OVERRUN
        self._pending_faults |= faults
        stats.cycles += 1
        # ASC_Status at its cycle time, and at once when a fault appears that the previous one
        # did not carry: the fault is on the bus within the cycle that saw it, not up to a
        # status period later (an overrun only counts: a frame more would add to the lateness)
        appeared = self._pending_faults & ~self._last_status_faults & ~FaultFlag.OVERRUN
        periodic = stats.cycles % self.outputs.status_every == 0
        if periodic or appeared:
            stats.status_on_fault += not periodic
            self._last_status_faults = self._pending_faults
            status = self.outputs.status(out.regime, out.slope_estimate, self._pending_faults, stats.overruns)
            if not self.listen_only:
                self._send(status)
            if self._telemetry_on:
                self._telemetry.publish_status(self._t_s(), self._status_fields(out))
            self._pending_faults = NO_FAULT
            marks[S_STATUS] = clock()
        latency_us = None if trigger_rx_ns is None else (tx_ns - trigger_rx_ns) / 1e3
        if self._telemetry_on:
            self._telemetry.publish_telemetry(self._t_s(), self._telemetry_fields(
                snapshot, out, torque_nm, mode, active, faults, compute_ns / 1e3, latency_us))
            marks[S_TELEMETRY] = clock()
        if self._frame_log is not None:
            self._flush_frame_log()
            marks[S_FRAME_LOG] = clock()
        if gc.get_count()[0] >= GC_YOUNG_OBJECTS:
            self._collect_garbage()
            marks[S_GC] = clock()
        stats.compute_us.add(compute_ns / 1e3)
        if not late_trigger:  # the period of the frame-triggered task is that of its trigger
            stats.cycle_started(start_ns / 1e9)
        if latency_us is not None:
            stats.rx_tx_latency_us.add(latency_us)
        if self._fed is not None:
            self._catch_up_twin(monitor_now_ns, trigger_rx_ns)
            marks[S_TWIN] = clock()
        marks[S_DONE] = clock()
        stats.stages.fold()

    def _flush_frame_log(self) -> None:
        """Write the frames this cycle queued (a BLF writer compresses a block now and then:
        milliseconds that must not fall between a trigger and its answer)."""
        flush = getattr(self._frame_log, "flush", None)
        if flush is not None:
            flush()

    def _collect_garbage(self) -> None:
        """The collector's young generations, at the end of a cycle; the oldest every
        hundredth time (the start-up objects are frozen out of it, ecu/main.py)."""
        self.stats.gc_runs += 1
        gc.collect(2 if self.stats.gc_runs % 100 == 0 else 1)

    def _apply_calibration(self) -> None:
        """Swap in the parameter set the calibration thread validated, whole, before this
        cycle computes anything: a cycle never runs on a mix of old and new values."""
        update = self._calibration.take_update()
        if update is None:
            return
        self._recalibrate(update.settings)
        self._calibration.applied(update, cycle=self.stats.cycles, t_s=self._t_s())

    def _recalibrate(self, settings: EcuSettings) -> None:
        """Run on ``settings`` from now on: the controller (its state carried over) and the
        output envelope (the prewarm twin takes the same step at the same cycle boundary)."""
        self.settings = settings
        self.controller = self.controller.recalibrated(settings)
        self._output.envelope = TorqueEnvelope.of(settings.envelope)

    def _mode(self, out: EcuOutput, torque_nm: float, safe: bool) -> tuple[AscMode, bool]:
        """Mode and Active of a frame carrying ``torque_nm``: a torque the engine must apply
        is always Active (the ramp-out of the safe state included)."""
        moving = torque_nm != 0.0
        if self.mode == MODE_NONE:
            return AscMode.OFF, False
        if self.listen_only:
            return AscMode.PASSIVE, False
        if safe:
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
        return NO_FAULT

    def _send_final_frame(self) -> None:
        """On stop: the compensation ramps out first, one frame per period at the safe
        state's rate (0 Nm at once would be the very torque step the ECU exists to avoid),
        then the final frame, 0 Nm and Mode OFF, the last ASC_TorqueComp of the run."""
        if self.listen_only:
            return
        for _ in range(self._output.cycles_to_zero()):
            time.sleep(self._wall_period_ns / 1e9)
            torque_nm = self._output.apply(0.0, ramping_out=True)
            if torque_nm == 0.0:   # this period's frame is the final one
                break
            self._send_blocking(self.outputs.compensation(torque_nm, AscMode.RAMP_OUT, True), "ramp-out")
            self.stats.stop_ramp_frames += 1
        self._send_blocking(self.outputs.compensation(self._output.apply(0.0, ramping_out=True), AscMode.OFF, False),
                            "final")

    def _send_blocking(self, frame, what: str) -> None:
        try:
            self._bus.send(frame.to_can_message(), timeout=0.1)
        except can.CanError as exc:
            log.warning("%s ASC_TorqueComp not sent: %s", what, exc)

    # -- telemetry -------------------------------------------------------------------------
    def _t_s(self) -> float:
        if self.task.time_base == "frames":
            return self.stats.cycles * self.settings.period_s
        return (time.monotonic_ns() - self._t0_ns) / 1e9 / self._scale

    def _telemetry_fields(self, snapshot, out: EcuOutput, torque_nm: float, mode: AscMode, active: bool,
                          faults: FaultFlag, compute_us: float, latency_us: float | None) -> dict:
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
            "compensation_nm": torque_nm, "active": active, "mode": mode.name,
            "applied_compensation_nm": out.applied_compensation_nm, "torque_measured": out.torque_measured,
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


class _SilentBus:
    """The prewarm twin's bus: takes every frame and sends nothing."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def recv(self, timeout: float | None = None) -> None:
        return None


__all__ = ["EcuRunStats", "EcuService", "INPUT_MESSAGES"]
