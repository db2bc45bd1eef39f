"""The plant's side of the bus contract: it plays the engine (EMS) and brake/ESC modules."""

from __future__ import annotations

from dataclasses import dataclass

from cantools.database.can import Database

from antishuffle.bus import AscMode, MessageCodec, ReceiveMonitor
from antishuffle.bus.codec import EncodedFrame
from antishuffle.bus.contract import (
    COMPENSATION_MESSAGE,
    ENGINE_MESSAGE,
    FRONT_WHEELS_MESSAGE,
    REAR_WHEELS_MESSAGE,
    RPM_PER_RAD_S,
    STATUS_MESSAGE,
)
from plant_sim.sensors import SensorReadings

APPLIED_MODES = (AscMode.ACTIVE, AscMode.RAMP_OUT)


def sensor_frames(codec: MessageCodec, reading: SensorReadings, demand_nm: float,
                  actual_nm: float) -> list[EncodedFrame]:
    """One cycle's frames, in the order they go out: rear wheels, engine, front (driven)
    wheels last, since the front frame triggers the ECU's task.  Values outside the DBC
    range are saturated, as a real sensor's output is."""
    def frame(name: str, values: dict) -> EncodedFrame:
        return codec.encode(name, codec.saturate(name, values))
    return [
        frame(REAR_WHEELS_MESSAGE, {"WheelSpeedRL": reading.wheel_speed_rl_rad_s,
                                    "WheelSpeedRR": reading.wheel_speed_rr_rad_s}),
        frame(ENGINE_MESSAGE, {"EngineSpeed": reading.engine_speed_rad_s * RPM_PER_RAD_S,
                               "DriverDemandTorque": demand_nm, "ActualTorque": actual_nm}),
        frame(FRONT_WHEELS_MESSAGE, {"WheelSpeedFL": reading.wheel_speed_fl_rad_s,
                                     "WheelSpeedFR": reading.wheel_speed_fr_rad_s}),
    ]


@dataclass(frozen=True, slots=True)
class EcuCommand:
    compensation_nm: float   # what the engine applies on top of the demand (0 when not valid)
    valid: bool              # ASC_TorqueComp fresh, E2E good, Active with an applying mode


class EcuFrames:
    """Receive side of the engine module: the ECU's compensation and status."""

    def __init__(self, database: Database, timeout_cycles: float) -> None:
        self.monitor = ReceiveMonitor(database, (COMPENSATION_MESSAGE, STATUS_MESSAGE),
                                      timeout_cycles=timeout_cycles)
        self.compensation_id = database.get_message_by_name(COMPENSATION_MESSAGE).frame_id
        self.status_id = database.get_message_by_name(STATUS_MESSAGE).frame_id

    def feed(self, frame_id: int, data: bytes, timestamp_ns: int, dlc: int, is_extended_id: bool) -> bool:
        """Take one frame; True when it is an accepted ASC_TorqueComp."""
        result = self.monitor.update(frame_id, data, timestamp_ns, dlc=dlc, is_extended_id=is_extended_id)
        return result.ok and frame_id == self.compensation_id

    def command(self, now_ns: int) -> EcuCommand:
        self.monitor.check_timeouts(now_ns)
        values = self.monitor.values(COMPENSATION_MESSAGE)
        if values is None or not values["Active"] or int(values["Mode"]) not in APPLIED_MODES:
            return EcuCommand(0.0, values is not None)
        return EcuCommand(float(values["TorqueComp"]), True)

    def status(self) -> dict | None:
        return self.monitor.values(STATUS_MESSAGE)
