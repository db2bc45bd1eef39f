"""Scenario files: what the car is asked to do and where (config/scenarios/*.toml).

A scenario is data: initial speed and torque (the plant starts in quasi-static equilibrium),
the road sequence (by time or by distance), the driver's demand-torque profile as a list of
events (steps, linear ramps, raised-cosine transitions), and the sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from antishuffle.config.loader import ConfigError, read_toml, validate_model
from antishuffle.config.physics import Road, load_roads, load_vehicle
from antishuffle.config.schema import StrictModel
from antishuffle.physics import VehicleParams
from antishuffle.resources import config_file


class RoadSegmentEntry(StrictModel):
    road: str = Field(min_length=1)
    from_s: float | None = Field(None, ge=0.0)
    from_m: float | None = Field(None, ge=0.0)

    @model_validator(mode="after")
    def _one_start(self) -> "RoadSegmentEntry":
        if (self.from_s is None) == (self.from_m is None):
            raise ValueError("give exactly one of from_s (time) or from_m (distance)")
        return self


class DemandEvent(StrictModel):
    kind: Literal["step", "ramp", "raised_cosine"]
    at_s: float = Field(ge=0.0)
    to_nm: float
    duration_s: float = Field(0.0, ge=0.0)

    @model_validator(mode="after")
    def _duration(self) -> "DemandEvent":
        if self.kind == "step" and self.duration_s != 0.0:
            raise ValueError("a step has no duration_s")
        if self.kind != "step" and self.duration_s <= 0.0:
            raise ValueError(f"a {self.kind} needs duration_s > 0")
        return self


class DemandSection(StrictModel):
    initial_nm: float
    events: list[DemandEvent] = Field(default_factory=list)

    @model_validator(mode="after")
    def _ordered(self) -> "DemandSection":
        end = -math.inf
        for index, event in enumerate(self.events):
            if event.at_s < end:
                raise ValueError(f"events[{index}] starts at {event.at_s} s, before the previous one ends ({end} s)")
            end = event.at_s + event.duration_s
        return self


class NoiseSection(StrictModel):
    enabled: bool = True
    seed: int = 1
    engine_speed_sigma_rad_s: float = Field(0.1, ge=0.0)
    wheel_speed_sigma_rad_s: float = Field(0.02, ge=0.0)


class ScenarioConfig(StrictModel):
    name: str = Field(min_length=1)
    description: str = ""
    duration_s: float = Field(gt=0.0)
    plant_step_s: float = Field(0.0005, gt=0.0, le=0.005)
    initial_speed_m_s: float = Field(gt=0.0)
    initial_torque_nm: float
    vehicle_file: str = "../vehicle.toml"
    # values that differ from the vehicle file for this scenario's car, e.g. { mass_kg = 1650.0 }
    # (the ECU keeps its own model: a scenario may test it against another car)
    vehicle: dict[str, float] = Field(default_factory=dict)
    roads_file: str = "../roads.toml"
    road_sequence: list[RoadSegmentEntry] = Field(min_length=1)
    demand: DemandSection
    noise: NoiseSection = NoiseSection()

    @model_validator(mode="after")
    def _sequence(self) -> "ScenarioConfig":
        by_time = self.road_sequence[0].from_s is not None
        starts = []
        for index, seg in enumerate(self.road_sequence):
            if (seg.from_s is not None) != by_time:
                raise ValueError(f"road_sequence[{index}]: mix of from_s and from_m; use one kind")
            starts.append(seg.from_s if by_time else seg.from_m)
        if starts[0] != 0.0:
            raise ValueError("road_sequence[0] must start at 0")
        if any(b <= a for a, b in zip(starts, starts[1:])):
            raise ValueError("road_sequence starts must increase")
        return self


@dataclass(frozen=True)
class DemandProfile:
    """The driver's demand torque u0(t) [Nm]."""

    initial_nm: float
    events: tuple[DemandEvent, ...]

    def torque_nm(self, t_s: float, *, left_limit: bool = False) -> float:
        """u0(t_s); with ``left_limit`` the limit from the left, i.e. a step at exactly t_s has
        not happened yet (what an integration step that *ends* at t_s must use)."""
        level = self.initial_nm
        for event in self.events:
            if t_s < event.at_s or (left_limit and t_s == event.at_s):
                return level
            end = event.at_s + event.duration_s
            if t_s < end:
                fraction = (t_s - event.at_s) / event.duration_s
                if event.kind == "raised_cosine":
                    fraction = 0.5 - 0.5 * math.cos(math.pi * fraction)
                return level + (event.to_nm - level) * fraction
            level = event.to_nm
        return level

    def tip_ins_s(self) -> list[float]:
        """Start times of the rising events (a step, ramp or raised cosine to a higher torque):
        where shuffle is provoked and the metrics' windows start."""
        tips = []
        level = self.initial_nm
        for event in self.events:
            if event.to_nm > level:
                tips.append(event.at_s)
            level = event.to_nm
        return tips


@dataclass(frozen=True)
class RoadSchedule:
    """Which road is under the car, by time or by travelled distance."""

    road_ids: tuple[str, ...]
    starts: tuple[float, ...]
    by_distance: bool

    def index_at(self, t_s: float, distance_m: float) -> int:
        position = distance_m if self.by_distance else t_s
        index = 0
        for i, start in enumerate(self.starts):
            if position >= start:
                index = i
        return index


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    source: Path
    duration_s: float
    plant_step_s: float
    initial_speed_m_s: float
    initial_torque_nm: float
    params: VehicleParams
    roads: dict[str, Road]
    schedule: RoadSchedule
    demand: DemandProfile
    noise: NoiseSection

    def periods(self, period_s: float) -> tuple[int, int]:
        """(periods of ``period_s`` in the run, plant steps per period); the period must be a
        whole number of plant steps."""
        h = self.plant_step_s
        per_period = round(period_s / h)
        if per_period < 1 or abs(per_period * h - period_s) > 1e-12:
            raise ValueError(f"ECU period {period_s} s is not a multiple of the plant step {h} s")
        return round(self.duration_s / period_s), per_period


def scenario_path(name_or_path: str | Path) -> Path:
    """A scenario by name (``paper`` -> config/scenarios/paper.toml) or by path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        return candidate
    return config_file("scenarios", f"{name_or_path}.toml")


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = scenario_path(name_or_path)
    if not path.exists():
        available = sorted(p.stem for p in config_file("scenarios").glob("*.toml"))
        raise ConfigError(path, "", f"no such scenario (shipped: {', '.join(available)})")
    cfg = validate_model(ScenarioConfig, read_toml(path), path)
    params = load_vehicle(path.parent / cfg.vehicle_file, overrides=cfg.vehicle, overridden_in=path)
    roads = load_roads(path.parent / cfg.roads_file)
    for index, seg in enumerate(cfg.road_sequence):
        if seg.road not in roads:
            raise ConfigError(path, f"road_sequence[{index}].road",
                              f"unknown road '{seg.road}' (known: {', '.join(sorted(roads))})")
    by_distance = cfg.road_sequence[0].from_m is not None
    schedule = RoadSchedule(
        road_ids=tuple(seg.road for seg in cfg.road_sequence),
        starts=tuple((seg.from_m if by_distance else seg.from_s) for seg in cfg.road_sequence),
        by_distance=by_distance,
    )
    return Scenario(
        name=cfg.name, description=cfg.description, source=path, duration_s=cfg.duration_s,
        plant_step_s=cfg.plant_step_s, initial_speed_m_s=cfg.initial_speed_m_s,
        initial_torque_nm=cfg.initial_torque_nm, params=params, roads=roads, schedule=schedule,
        demand=DemandProfile(cfg.demand.initial_nm, tuple(cfg.demand.events)), noise=cfg.noise,
    )
