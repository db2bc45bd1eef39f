"""Schema of the plant's service config (config/services/plant-*.toml): bus, pacing, actuator, telemetry."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from antishuffle.config.loader import ConfigProblem, load_model, referenced_file, resolve_reference
from antishuffle.config.schema import StrictModel
from antishuffle.config.services import BusSection, TelemetrySection
from antishuffle.errors import raise_problems


class PacingSection(StrictModel):
    mode: Literal["realtime", "lockstep"] = Field(
        description="realtime: wall clock; lockstep: as fast as possible, waiting for each answer")
    answer_timeout_s: float = Field(1.0, gt=0.0, le=60.0,
                                    description="lockstep: longest wait for the ECU's frame of a cycle")
    start_timeout_s: float = Field(30.0, gt=0.0, le=600.0,
                                   description="lockstep: longest wait for the ECU's first answer")
    cpu_affinity: tuple[int, ...] = Field((), strict=False, description="realtime: the CPUs the plant may run on; [] = any")
    wake_early_us: int = Field(0, ge=0, le=5000, description=(
        "realtime, under SCHED_FIFO: stop sleeping this long before each period's deadline and wait "
        "for it polling, so that the frames go out on time rather than a wake-up latency late; 0 = "
        "sleep to the deadline"))
    time_scale: float = Field(1.0, ge=1.0, le=1000.0,
                              description="realtime: wall seconds per simulated second (> 1: slower than real "
                                          "time, for an emulated target; the ECU needs the same scale)")


class ActuatorSection(StrictModel):
    delay_s: float = Field(0.0, ge=0.0, le=0.1, description="transport + actuator delay of the compensation")
    ecu_timeout_cycles: float = Field(3.0, ge=1.0, le=50.0,
                                      description="no valid ASC_TorqueComp for this long: demand torque alone")


class PlantServiceConfig(StrictModel):
    scenario: str = Field("paper", min_length=1,
                          description="a shipped scenario's name, or a .toml path read from this file's folder")
    bus: BusSection
    pacing: PacingSection
    actuator: ActuatorSection = ActuatorSection()
    telemetry: TelemetrySection = TelemetrySection()


def load_plant_service_config(path: Path | str) -> PlantServiceConfig:
    """Load and validate a plant service config; the files it names (a scenario given as a
    path, the Zenoh config when telemetry is on) must exist, else each missing one is
    reported with its key."""
    cfg = load_model(PlantServiceConfig, path)
    references = [("scenario", cfg.scenario)] if _is_path(cfg.scenario) else []
    if cfg.telemetry.enabled:
        references.append(("telemetry.zenoh_config", cfg.telemetry.zenoh_config))
    raise_problems(found for key, value in references
                   if isinstance(found := resolve_reference(path, key, value), ConfigProblem))
    return cfg


def _is_path(scenario: str) -> bool:
    return scenario.endswith(".toml") or "/" in scenario


def scenario_source(path: Path | str, cfg: PlantServiceConfig) -> str | Path:
    """The scenario the service config ``cfg`` (read from ``path``) names: a shipped name
    as is, a path resolved against the config's folder."""
    return referenced_file(path, "scenario", cfg.scenario) if _is_path(cfg.scenario) else cfg.scenario
