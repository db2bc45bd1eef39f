"""The ECU's side of the bus contract: input frames -> ``EcuInputs``, outputs -> frames.

Decoding only through the DBC (``antishuffle.bus``); values are used only while their
message is valid (received in time, CRC and counter good, DLC and ranges right).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

from cantools.database.can import Database

from antishuffle.bus import AscMode, FaultFlag, MessageCodec, ReceiveMonitor, RoadClass
from antishuffle.bus.codec import EncodedFrame
from antishuffle.bus.contract import (
    COMPENSATION_MESSAGE,
    ECU_NODE,
    ENGINE_MESSAGE,
    FRONT_WHEELS_MESSAGE,
    RAD_S_PER_RPM,
    REAR_WHEELS_MESSAGE,
    ROAD_CLASS_BY_REGIME,
    SENSOR_MESSAGES,
    STATUS_MESSAGE,
    TRIGGER_MESSAGE,
)
from antishuffle.bus.dbc import messages_sent_by
from antishuffle.physics import VehicleParams
from ecu.controller import EcuInputs
from ecu.plausibility import PlausibilityLimits, PlausibilityMonitor

INPUT_MESSAGES = SENSOR_MESSAGES


@dataclass(frozen=True, slots=True)
class InputSnapshot:
    inputs: EcuInputs | None        # None unless every input message is valid and plausible
    invalid_messages: tuple[str, ...]
    plausibility_faults: FaultFlag = FaultFlag(0)   # plausibility, babble, foreign sender


class InputStage:
    """Receive monitor over the three input messages, plausibility checks, and the
    conversion to SI units."""

    def __init__(self, database: Database, params: VehicleParams, timeout_cycles: float,
                 plausibility: PlausibilityLimits = PlausibilityLimits(),
                 max_unknown_frames_per_cycle: int = 100, shadow: bool = False,
                 rejected_trigger_starts_cycle: bool = False) -> None:
        self.monitor = ReceiveMonitor(database, INPUT_MESSAGES, timeout_cycles=timeout_cycles)
        self.plausibility = PlausibilityMonitor(plausibility, params.gear_ratio, params.wheel_radius_m)
        self._r = params.wheel_radius_m
        self.trigger_id = database.get_message_by_name(TRIGGER_MESSAGE).frame_id
        self._own_ids = {m.frame_id for m in messages_sent_by(database, ECU_NODE)}   # not the XCP frames
        # shadow (listen-only): frames with this ECU's ids are the live ECU's, not a forger's
        self._shadow = shadow
        # lockstep (frames are the clock): a trigger frame that fails its checks still starts
        # the cycle, which answers in the safe state and flags the fault, as the deadline does
        # in realtime; otherwise the ECU would fall silent for the whole fault
        self._rejected_trigger_starts_cycle = rejected_trigger_starts_cycle
        # an EMS_EngineData accepted since the last cycle read them; its start value is never
        # read: no cycle has valid inputs before an engine frame was accepted
        self._engine_fresh = False   # pragma: no mutate
        self._sent: collections.deque[tuple[int, bytes]] = collections.deque(maxlen=16)
        self._max_unknown = max_unknown_frames_per_cycle
        self._unknown = 0
        self._pending = FaultFlag(0)
        codec = MessageCodec(database)
        self._cycle_s = {name: (database.get_message_by_name(name).cycle_time / 1000.0,
                                codec.e2e_config(name).counter_modulus) for name in INPUT_MESSAGES}
        self._counters: dict[str, int] = {}

    def note_sent(self, frame_id: int, data: bytes) -> None:
        """What this ECU sent: its echo (udp_multicast loops frames back) is not foreign."""
        self._sent.append((frame_id, bytes(data)))

    def feed(self, frame_id: int, data: bytes, timestamp_ns: int, dlc: int, is_extended_id: bool) -> bool:
        """Take one frame; True when it starts a cycle: an accepted trigger frame (lockstep:
        any frame with the trigger's id)."""
        if frame_id in self._own_ids and not is_extended_id:
            if not self._shadow and (frame_id, bytes(data)) not in self._sent:
                self._pending |= FaultFlag.FOREIGN_SENDER
            return False
        result = self.monitor.update(frame_id, data, timestamp_ns, dlc=dlc, is_extended_id=is_extended_id)
        if result.ok:
            # The sender's time between two frames is its cycle times the counter step; the
            # arrival times are not (a loaded receiver reads frames in bursts).
            cycle_s, modulus = self._cycle_s[result.message_name]
            previous = self._counters.get(result.message_name)
            elapsed_s = None if previous is None else ((result.counter - previous) % modulus) * cycle_s
            self._counters[result.message_name] = result.counter
            self._pending |= self.plausibility.on_frame(result.message_name, result.signals, elapsed_s)
            self._engine_fresh |= result.message_name == ENGINE_MESSAGE
        elif result.message_name is None:
            self._unknown += 1
        is_trigger = frame_id == self.trigger_id and not is_extended_id
        return is_trigger and (result.ok or self._rejected_trigger_starts_cycle)

    def snapshot(self, now_ns: int) -> InputSnapshot:
        """This cycle's inputs; None (with the reasons) unless all are valid and plausible."""
        return self.read_inputs(*self.check_inputs(now_ns))

    def check_inputs(self, now_ns: int) -> tuple[tuple[str, ...], FaultFlag]:
        """First half of ``snapshot``: the messages timed out at ``now_ns`` and the faults
        seen since the last call (foreign sender, babble, per-frame plausibility)."""
        invalid = self.monitor.check_timeouts(now_ns)
        faults, self._pending = self._pending, FaultFlag(0)
        if self._unknown > self._max_unknown:
            faults |= FaultFlag.BUS_BABBLE
        self._unknown = 0
        return invalid, faults

    def read_inputs(self, invalid: tuple[str, ...], faults: FaultFlag) -> InputSnapshot:
        """Second half of ``snapshot``: cross-message plausibility and the SI inputs."""
        engine_fresh, self._engine_fresh = self._engine_fresh, False
        if invalid:
            self.plausibility.forget()
            self._counters.clear()
            return InputSnapshot(None, invalid, faults)
        engine = self.monitor.values(ENGINE_MESSAGE)
        front = self.monitor.values(FRONT_WHEELS_MESSAGE)
        rear = self.monitor.values(REAR_WHEELS_MESSAGE)
        faults |= self.plausibility.check_cycle(
            engine["EngineSpeed"] * RAD_S_PER_RPM, front["WheelSpeedFL"], front["WheelSpeedFR"],
            rear["WheelSpeedRL"], rear["WheelSpeedRR"])
        if faults:
            return InputSnapshot(None, (), faults)
        inputs = EcuInputs(
            engine_speed_rad_s=engine["EngineSpeed"] * RAD_S_PER_RPM,
            wheel_speed_rad_s=0.5 * (front["WheelSpeedFL"] + front["WheelSpeedFR"]),
            vehicle_speed_m_s=0.5 * self._r * (rear["WheelSpeedRL"] + rear["WheelSpeedRR"]),
            demand_torque_nm=engine["DriverDemandTorque"],
            # what the engine says it applied on top of the demand, over the period that ends
            # with this frame; only from a frame of this cycle (one lost frame leaves the last
            # values valid, but they describe the period before)
            applied_compensation_nm=engine["ActualTorque"] - engine["DriverDemandTorque"] if engine_fresh else None,
        )
        return InputSnapshot(inputs, ())


class InputGate:
    """After any invalid cycle, inputs must stay valid for ``recovery_s`` before control resumes."""

    def __init__(self, recovery_s: float) -> None:
        self._recovery_s = recovery_s
        self._valid_for_s = math.inf      # never invalid yet: open from the start

    def update(self, valid: bool, dt_s: float) -> bool:
        if not valid:
            self._valid_for_s = 0.0
            return False
        self._valid_for_s += dt_s
        return self._valid_for_s >= self._recovery_s - 1e-9


class OutputStage:
    """Encodes ASC_TorqueComp every cycle and ASC_Status at its DBC cycle time."""

    def __init__(self, database: Database, period_s: float) -> None:
        self.codec = MessageCodec(database)
        status_cycle_ms = database.get_message_by_name(STATUS_MESSAGE).cycle_time
        self.status_every = max(1, round(status_cycle_ms / 1000.0 / period_s))
        self._slope_range = self.codec.signal_range(STATUS_MESSAGE, "SlopeEstimate")
        self._torque_range = self.codec.signal_range(COMPENSATION_MESSAGE, "TorqueComp")

    def compensation(self, torque_nm: float, mode: AscMode, active: bool) -> EncodedFrame:
        torque = min(max(torque_nm, self._torque_range.minimum), self._torque_range.maximum)
        return self.codec.encode(COMPENSATION_MESSAGE, {"TorqueComp": torque, "Mode": int(mode),
                                                        "Active": int(active)})

    def status(self, regime: str, slope_estimate: float, faults: FaultFlag, overruns: int) -> EncodedFrame:
        slope = slope_estimate if math.isfinite(slope_estimate) else 0.0
        slope = min(max(slope, self._slope_range.minimum), self._slope_range.maximum)
        return self.codec.encode(STATUS_MESSAGE, {
            "RoadClass": int(ROAD_CLASS_BY_REGIME.get(regime, RoadClass.UNKNOWN)),
            "SlopeEstimate": slope,
            "FaultFlags": int(faults) & 0xFFFF,
            "OverrunCount": min(overruns, 255),
        })
