"""Schema of config/ecu_service.toml: how the ECU process runs (bus, task, telemetry)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from antishuffle.config.loader import load_model
from antishuffle.config.services import BusSection, TelemetrySection


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TaskSection(_Strict):
    trigger: Literal["frame", "timer"] = Field(
        description="frame: run on the arrival of ESC_WheelSpeedFront; timer: on the ECU's own 20 ms clock")
    time_base: Literal["monotonic", "frames"] = Field(
        "monotonic", description="frames: one period per trigger frame (lockstep with a simulator)")
    deadline_margin_s: float = Field(0.005, ge=0.0, le=0.1,
                                     description="frame trigger: run anyway (inputs stale) after period + margin")
    input_timeout_cycles: float = Field(3.0, ge=1.0, le=50.0)
    recovery_s: float = Field(0.1, ge=0.0, le=10.0,
                              description="inputs valid this long before control resumes after a fault")
    realtime_priority: int = Field(0, ge=0, le=99, description="SCHED_FIFO priority; 0 = normal scheduling")


class EcuServiceConfig(_Strict):
    controller: str = Field("alqt", description="none | flqt-<regime> | alqt")
    ecu_config: str = Field("ecu.toml", description="controller tuning, relative to this file")
    bus: BusSection
    task: TaskSection
    telemetry: TelemetrySection = TelemetrySection()


def load_ecu_service_config(path: Path | str) -> EcuServiceConfig:
    return load_model(EcuServiceConfig, path)
