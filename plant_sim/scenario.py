"""Scenario files: what the car is asked to do and where (config/scenarios/*.toml).

A scenario is data: initial speed and torque (the plant starts in quasi-static equilibrium),
the road sequence (by time or by distance), the driver's demand-torque profile as a list of
events (steps, linear ramps, raised-cosine transitions), and the sensor noise.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationInfo, field_validator

from antishuffle.config.loader import ConfigError, ConfigProblem, load_referenced, read_toml, validate_model
from antishuffle.config.physics import Road, load_roads, load_vehicle
from antishuffle.config.schema import KeyPath, StrictModel, raise_key_problems
from antishuffle.errors import raise_problems
from antishuffle.physics import VehicleParams
from antishuffle.physics.driveline import quasi_static_torque_range_nm
from antishuffle.resources import config_file

DEFAULT_PLANT_STEP_S = 0.0005
MAX_PLANT_STEP_S = 0.001
# The trace keeps every plant step (11 float columns and a road index, 92 bytes): one hour
# at the default step is 0.66 GB, more than these machines may hold twice (the metrics copy).
MAX_PLANT_STEPS = 7_200_000
MAX_INITIAL_SPEED_M_S = 100.0    # 360 km/h: beyond any car the vehicle model describes


class RoadSegmentEntry(StrictModel):
    road: str = Field(min_length=1)
    from_s: float | None = Field(None, ge=0.0)
    from_m: float | None = Field(None, ge=0.0)

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        if self.from_s is None and self.from_m is None:
            yield (), "give one of from_s (start time) or from_m (start distance)"
        elif self.from_s is not None and self.from_m is not None:
            yield ("from_m",), "give one of from_s (start time) or from_m (start distance), not both"

    @property
    def start(self) -> float:
        """Where the segment starts: s (``from_s``) or m (``from_m``)."""
        return self.from_s if self.from_s is not None else self.from_m


class DemandEvent(StrictModel):
    kind: Literal["step", "ramp", "raised_cosine"]
    at_s: float = Field(ge=0.0)
    to_nm: float
    duration_s: float = Field(0.0, ge=0.0)

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        if self.kind == "step" and self.duration_s != 0.0:
            yield ("duration_s",), "a step has no duration_s (use a ramp or raised_cosine for a transition)"
        if self.kind != "step" and self.duration_s <= 0.0:
            yield ("duration_s",), f"a {self.kind} needs duration_s > 0"


class DemandSection(StrictModel):
    initial_nm: float
    events: list[DemandEvent] = Field(default_factory=list)

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        for index in range(1, len(self.events)):
            previous, event = self.events[index - 1], self.events[index]
            end = previous.at_s + previous.duration_s
            if event.at_s < end:
                yield (("events", index, "at_s"),
                       f"{event.at_s:g} s is before events[{index - 1}] ends ({end:g} s): events may not overlap "
                       f"and are listed in time order")


class NoiseSection(StrictModel):
    enabled: bool = True
    seed: int = Field(1, ge=0)    # numpy's generators take no negative seed
    engine_speed_sigma_rad_s: float = Field(0.1, ge=0.0)
    wheel_speed_sigma_rad_s: float = Field(0.02, ge=0.0)


class ScenarioConfig(StrictModel):
    name: str = Field(min_length=1)
    description: str = ""
    duration_s: float = Field(gt=0.0)
    # RK4 leaves its stability region on dry asphalt beyond ~1.3 ms at 5 m/s (docs/plant-spec.md)
    plant_step_s: float = Field(DEFAULT_PLANT_STEP_S, gt=0.0, le=MAX_PLANT_STEP_S)
    initial_speed_m_s: float = Field(gt=0.0, le=MAX_INITIAL_SPEED_M_S)
    initial_torque_nm: float
    vehicle_file: str | None = Field(None, description="default: the shipped config/vehicle.toml; "
                                                       "a relative path is read from this file's folder")
    # values that differ from the vehicle file for this scenario's car, e.g. { mass_kg = 1650.0 }
    # (the ECU keeps its own model: a scenario may test it against another car)
    vehicle: dict[str, float] = Field(default_factory=dict)
    roads_file: str | None = Field(None, description="default: the shipped config/roads.toml; "
                                                     "a relative path is read from this file's folder")
    road_sequence: list[RoadSegmentEntry] = Field(min_length=1)
    demand: DemandSection
    noise: NoiseSection = NoiseSection()

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        steps = self.duration_s / self.plant_step_s
        if steps > MAX_PLANT_STEPS:
            yield ("duration_s",), (f"{self.duration_s:g} s is {steps:.3g} plant steps of {self.plant_step_s:g} s; "
                                    f"a run records every step, so at most {MAX_PLANT_STEPS:,} "
                                    f"({MAX_PLANT_STEPS * self.plant_step_s:g} s at this step): shorten it")

    @field_validator("road_sequence")
    @classmethod
    def _segments_in_the_run(cls, segments: list[RoadSegmentEntry], info: ValidationInfo) -> list[RoadSegmentEntry]:
        raise_key_problems("road_sequence", _segment_problems(segments, info.data.get("duration_s")))
        return segments

    @field_validator("demand")
    @classmethod
    def _events_in_the_run(cls, demand: DemandSection, info: ValidationInfo) -> DemandSection:
        duration_s = info.data.get("duration_s")
        if duration_s is not None:
            raise_key_problems("demand", (
                (("events", index, "at_s"), f"{event.at_s:g} s is at or after the end of the run (duration_s = "
                                            f"{duration_s:g} s): the {event.kind} would never happen")
                for index, event in enumerate(demand.events) if event.at_s >= duration_s))
        return demand


def _segment_problems(segments: list[RoadSegmentEntry], duration_s: float | None) -> Iterator[tuple[KeyPath, str]]:
    """The road sequence's rules: one kind of start (time or distance) throughout, the first
    at 0, in increasing order, and (by time) each before the end of the run."""
    by_time = segments[0].from_s is not None
    kind, other = ("from_s", "from_m") if by_time else ("from_m", "from_s")
    unit = "s" if by_time else "m"
    previous = None
    for index, segment in enumerate(segments):
        if getattr(segment, kind) is None:
            yield (index, other), f"road_sequence[0] starts by {kind}: use {kind} in every segment"
            continue
        start = segment.start
        if index == 0 and start != 0.0:
            yield (0, kind), f"the first segment must start at 0, got {start:g} {unit}"
        if previous is not None and start <= previous:
            yield ((index, kind), f"{start:g} {unit} is not after the previous segment's start ({previous:g} {unit}): "
                                  f"segments are listed in order")
        if by_time and duration_s is not None and start >= duration_s:
            yield ((index, kind), f"{start:g} s is at or after the end of the run (duration_s = {duration_s:g} s): "
                                  f"the segment would never be driven")
        previous = start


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

    def periods(self, period_s: float, period_key: tuple[Path, str] | None = None) -> tuple[int, int]:
        """(periods of ``period_s`` in the run, plant steps per period).

        The run is ``duration_s`` rounded to whole periods.  A ``ConfigError`` when the period
        is not a whole number of plant steps, when the run is shorter than one period, or when
        an event or road starts in a tail the rounding drops.  ``period_key`` is the file and
        key the period comes from (the ECU config's ``controller.period_s``): a period that is
        not a whole number of default plant steps is blamed there, else ``plant_step_s``.
        """
        h = self.plant_step_s
        per_period = round(period_s / h)
        if per_period < 1 or abs(per_period * h - period_s) > 1e-12:
            raise ConfigError.of([self._step_problem(period_s, period_key)])
        n_periods = round(self.duration_s / period_s)
        if n_periods < 1:
            raise ConfigError(self.source, "duration_s", f"{self.duration_s:g} s is shorter than one ECU period "
                                                         f"({period_s:g} s): give at least {period_s:g} s")
        raise_problems(self._dropped_tail_problems(n_periods * period_s, period_s))
        return n_periods, per_period

    def _step_problem(self, period_s: float, period_key: tuple[Path, str] | None) -> ConfigProblem:
        h = self.plant_step_s
        default_steps = period_s / DEFAULT_PLANT_STEP_S
        if period_key is not None and abs(default_steps - round(default_steps)) * DEFAULT_PLANT_STEP_S > 1e-12:
            whole = max(1, round(period_s / h)) * h
            return ConfigProblem(*period_key, f"{period_s:g} s is not a whole number of plant steps "
                                              f"({h:g} s, plant_step_s of {self.source}): use e.g. {whole:g} s")
        return ConfigProblem(self.source, "plant_step_s",
                             f"{h:g} s does not divide the ECU period ({period_s:g} s): the ECU samples the "
                             f"plant between whole steps; use a divisor of it, e.g. {DEFAULT_PLANT_STEP_S:g} s")

    def _dropped_tail_problems(self, end_s: float, period_s: float) -> Iterator[ConfigProblem]:
        """Events and (by time) roads that start before ``duration_s`` but at or after
        ``end_s``, where the run, rounded to whole periods, stops.  Those at or after
        ``duration_s`` are a shortened copy's (warm-up, tests: the run's prefix), not a mistake."""
        starts = [(f"demand.events[{i}].at_s", event.at_s) for i, event in enumerate(self.demand.events)]
        if not self.schedule.by_distance:
            starts += [(f"road_sequence[{i}].from_s", start) for i, start in enumerate(self.schedule.starts)]
        for key, start_s in starts:
            if end_s <= start_s < self.duration_s:
                yield ConfigProblem(self.source, key, (
                    f"{start_s:g} s is after the run's last ECU period ends: duration_s = {self.duration_s:g} s "
                    f"runs whole periods of {period_s:g} s, to {end_s:g} s; give duration_s of at least "
                    f"{(math.floor(start_s / period_s + 1e-9) + 1) * period_s:g} s"))


def _start_problems(cfg: ScenarioConfig, road: Road, params: VehicleParams, path: Path) -> Iterator[ConfigProblem]:
    """The plant starts in quasi-static equilibrium (``quasi_static_state``): the first road
    must carry ``initial_torque_nm`` at ``initial_speed_m_s``.  Near standstill it carries
    little (the slip's denominator is held), and no road carries more than its peak."""
    speed, torque = cfg.initial_speed_m_s, cfg.initial_torque_nm

    def carries(speed_m_s: float) -> bool:
        low_nm, high_nm = quasi_static_torque_range_nm(speed_m_s, road.tyre, params)
        return low_nm <= torque <= high_nm

    low_nm, high_nm = quasi_static_torque_range_nm(speed, road.tyre, params)
    if low_nm <= torque <= high_nm:
        return
    start = (f"no quasi-static start: the first road ({road.road_id}) carries {low_nm:.1f} to {high_nm:.1f} Nm "
             f"at {speed:g} m/s, not {torque:g} Nm")
    # the lowest speed that carries the torque: up a geometric ladder, then bisected
    ladder = [speed * 1.25 ** k for k in range(1, 80)]
    above = next((v for v in ladder if carries(v)), None)
    if above is None or above > MAX_INITIAL_SPEED_M_S:
        yield ConfigProblem(path, "initial_torque_nm", f"{start} (nor at any speed): give a torque in that range")
        return
    below = above / 1.25
    for _ in range(40):
        if carries(middle := 0.5 * (below + above)):
            above = middle
        else:
            below = middle
    yield ConfigProblem(path, "initial_speed_m_s", f"{start}: give at least {_round_up(above):g} m/s for "
                                                   f"{torque:g} Nm, or initial_torque_nm in that range")


def _round_up(value: float) -> float:
    """``value`` rounded up to two significant digits (a suggestion that still holds)."""
    unit = 10.0 ** (math.floor(math.log10(value)) - 1)
    return math.ceil(value / unit - 1e-9) * unit


def scenario_path(name_or_path: str | Path) -> Path:
    """A scenario by name (``paper`` -> config/scenarios/paper.toml) or by path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        return candidate
    return config_file("scenarios", f"{name_or_path}.toml")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario and the vehicle and roads files it names; every problem found (in the
    scenario, in a file it names, a road it names that the roads file lacks) is reported at
    once, each with its file and key."""
    path = scenario_path(name_or_path)
    if not path.exists():
        available = sorted(p.stem for p in config_file("scenarios").glob("*.toml"))
        raise ConfigError(path, "", f"no such scenario (shipped: {', '.join(available)})")
    cfg = validate_model(ScenarioConfig, read_toml(path), path)
    problems: list[ConfigProblem] = []
    params = load_referenced(path, "vehicle_file", cfg.vehicle_file or config_file("vehicle.toml"),
                             lambda file: load_vehicle(file, overrides=cfg.vehicle, overridden_in=path), problems)
    roads = load_referenced(path, "roads_file", cfg.roads_file or config_file("roads.toml"), load_roads, problems)
    if roads is not None:
        for index, seg in enumerate(cfg.road_sequence):
            if seg.road not in roads:
                problems.append(ConfigProblem(path, f"road_sequence[{index}].road",
                                              f"unknown road '{seg.road}' (known: {', '.join(sorted(roads))})"))
    if problems:
        raise ConfigError.of(problems)
    raise_problems(_start_problems(cfg, roads[cfg.road_sequence[0].road], params, path))
    by_distance = cfg.road_sequence[0].from_m is not None
    schedule = RoadSchedule(
        road_ids=tuple(seg.road for seg in cfg.road_sequence),
        starts=tuple(seg.start for seg in cfg.road_sequence),
        by_distance=by_distance,
    )
    return Scenario(
        name=cfg.name, description=cfg.description, source=path, duration_s=cfg.duration_s,
        plant_step_s=cfg.plant_step_s, initial_speed_m_s=cfg.initial_speed_m_s,
        initial_torque_nm=cfg.initial_torque_nm, params=params, roads=roads, schedule=schedule,
        demand=DemandProfile(cfg.demand.initial_nm, tuple(cfg.demand.events)), noise=cfg.noise,
    )
