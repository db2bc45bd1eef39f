"""Scenario suites: scenarios drawn from stated distributions, written as ordinary scenario files.

A suite is described by one TOML file (``config/suites/<name>.toml``): its seed, how many
scenarios, and the distribution of every quantity the generator draws.  ``generate`` turns
it into ``config/suites/<name>/<name>-NN.toml``, each a plain scenario file that
``antishuffle simulate --scenario`` runs like ``paper``.  The same description and seed
always give the same files (``check`` compares them), so a suite is reproducible from its
description alone and a changed generator shows up as a diff.

One scenario is a chain of tip-in cycles: at the base torque for a gap, a tip-in (step, ramp
or raised cosine) to a peak torque, held, then a tip-out (step, ramp or raised cosine) back
to the base.  Every cycle is on a new road (no road twice in a row); the road changes at the
start of the cycle's gap, at low torque as in ``paper``, or, with a stated probability,
during the previous cycle's tip-in.  The peak torque is drawn as the friction coefficient it asks
of a driven wheel (mu = i Te / (2 r Fz)), at most a stated share of the road's peak, so that
a heavy car gets more torque and no tip-in spins a wheel.  The car's mass is drawn too: the ECU keeps its own model
(config/vehicle.toml), so a suite also tests the controller against a car it was not
designed for.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w
from pydantic import Field, model_validator

from antishuffle.config.loader import ConfigError, ConfigProblem, load_model, load_referenced
from antishuffle.config.physics import load_roads, load_vehicle
from antishuffle.config.schema import KeyPath, StrictModel
from antishuffle.errors import raise_problems
from antishuffle.physics.driveline import quasi_static_torque_range_nm
from antishuffle.resources import config_file
from plant_sim.scenario import MAX_INITIAL_SPEED_M_S, load_scenario

SHAPES = ("step", "ramp", "raised_cosine")


class Uniform(StrictModel):
    """A value drawn uniformly from [min, max] (min == max: a constant)."""

    min: float
    max: float

    @model_validator(mode="after")
    def _ordered(self) -> "Uniform":
        if not self.min <= self.max:
            raise ValueError(f"min must not exceed max, got [{self.min}, {self.max}]")
        return self

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.min, self.max)) if self.max > self.min else self.min


class Shapes(StrictModel):
    """Relative weights of the event shapes, and the duration of a ramp / raised cosine."""

    step: float = Field(ge=0.0)
    ramp: float = Field(ge=0.0)
    raised_cosine: float = Field(ge=0.0)
    duration_s: Uniform

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        if self.step + self.ramp + self.raised_cosine <= 0.0:
            yield ("step",), "at least one shape needs a positive weight"
        if self.duration_s.min <= 0.0:
            yield ("duration_s", "min"), f"must be positive (a ramp or raised cosine takes time), " \
                                         f"got {self.duration_s.min:g}"

    def draw(self, rng: np.random.Generator) -> tuple[str, float]:
        weights = np.array([self.step, self.ramp, self.raised_cosine])
        kind = SHAPES[int(rng.choice(len(SHAPES), p=weights / weights.sum()))]
        duration = 0.0 if kind == "step" else round(self.duration_s.draw(rng), 3)
        return kind, duration


class SuiteConfig(StrictModel):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_-]+$")
    description: str = ""
    seed: int = Field(ge=0)
    count: int = Field(ge=1, le=1000)
    vehicle_file: str = "../vehicle.toml"     # relative to this file
    roads_file: str = "../roads.toml"
    roads: list[str] = Field(min_length=2)     # road ids the generator picks from
    cycles: tuple[int, int] = Field(strict=False)   # [min, max] tip-in cycles per scenario
    mass_kg: Uniform
    initial_speed_m_s: Uniform
    base_torque_nm: Uniform
    peak_friction: Uniform                     # mu the peak torque asks of a driven wheel
    max_friction_share: float = Field(0.8, gt=0.0, le=1.0)   # ... at most this share of the road's peak mu
    lead_s: float = Field(0.5, ge=0.0)         # extra time at base torque before the first tip-in
    gap_s: Uniform                             # at base torque before each tip-in
    hold_s: Uniform                            # at peak torque after the tip-in event
    tip_in: Shapes
    tip_out: Shapes
    change_during_tip_in: float = Field(ge=0.0, le=1.0)   # probability per road change
    change_after_tip_in_s: Uniform             # where in the tip-in such a change falls
    tail_s: float = Field(0.5, ge=0.0)         # at base torque after the last tip-out
    noise_seed_base: int = Field(1, ge=0)      # scenario k carries noise seed base + k

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        """The draws' signs and ranges, each at its key: a value outside them would be written
        into scenario files that do not load (a negative hold puts a tip-out before its tip-in)."""
        lo, hi = self.cycles
        if not 1 <= lo <= hi:
            yield ("cycles",), f"must be [min, max] with 1 <= min <= max, got {list(self.cycles)}"
        if not 0.0 < self.peak_friction.min:
            yield ("peak_friction", "min"), f"must be positive, got {self.peak_friction.min:g}"
        if not self.peak_friction.max < 1.0:
            yield ("peak_friction", "max"), f"must be below 1 (no road grips more), got {self.peak_friction.max:g}"
        if self.initial_speed_m_s.min <= 1.0:
            yield (("initial_speed_m_s", "min"), f"must exceed 1 m/s (the slip ratio is held below 0.5 m/s), "
                                                 f"got {self.initial_speed_m_s.min:g}")
        if self.initial_speed_m_s.max > MAX_INITIAL_SPEED_M_S:
            yield (("initial_speed_m_s", "max"), f"must be at most {MAX_INITIAL_SPEED_M_S:g} m/s (a scenario's "
                                                 f"limit), got {self.initial_speed_m_s.max:g}")
        for key in ("mass_kg", "gap_s"):
            if getattr(self, key).min <= 0.0:
                yield (key, "min"), f"must be positive, got {getattr(self, key).min:g}"
        for key in ("base_torque_nm", "hold_s", "change_after_tip_in_s"):
            if getattr(self, key).min < 0.0:
                yield (key, "min"), f"must not be negative, got {getattr(self, key).min:g}"
        if self.change_after_tip_in_s.max > self.hold_s.min >= 0.0:
            yield (("change_after_tip_in_s", "max"), f"must be at most hold_s.min ({self.hold_s.min:g} s): a "
                                                     f"change during a tip-in falls before its tip-out, got "
                                                     f"{self.change_after_tip_in_s.max:g}")
        if len(set(self.roads)) != len(self.roads):
            yield ("roads",), f"must be distinct, got {self.roads}"


@dataclass(frozen=True)
class Suite:
    config: SuiteConfig
    source: Path

    @property
    def directory(self) -> Path:
        """Where the suite's scenario files live: next to its description, under its name."""
        return self.source.parent / self.config.name

    def scenario_paths(self) -> list[Path]:
        """The generated scenario files, in order (raises if the suite was not generated)."""
        paths = [self.directory / f"{self.config.name}-{k:02d}.toml" for k in range(self.config.count)]
        missing = [p for p in paths if not p.exists()]
        if missing:
            raise ConfigError(self.source, "", f"{len(missing)} of its scenario files are missing (first: {missing[0]}); "
                                               f"run: antishuffle suite generate {self.source}")
        return paths


def load_suite(name_or_path: str | Path) -> Suite:
    """A suite by name (``train`` -> config/suites/train.toml) or by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        path = config_file("suites", f"{name_or_path}.toml")
    if not path.exists():
        available = sorted(p.stem for p in config_file("suites").glob("*.toml"))
        raise ConfigError(path, "", f"no such suite (shipped: {', '.join(available) or 'none'})")
    cfg = load_model(SuiteConfig, path)
    problems: list[ConfigProblem] = []   # every problem at once, a missing file at the key naming it
    params = load_referenced(path, "vehicle_file", cfg.vehicle_file, load_vehicle, problems)
    roads = load_referenced(path, "roads_file", cfg.roads_file, load_roads, problems)
    if roads is not None:
        problems += [ConfigProblem(path, f"roads[{index}]", f"unknown road '{road}' (known: {', '.join(sorted(roads))})")
                     for index, road in enumerate(cfg.roads) if road not in roads]
    raise_problems(problems)
    raise_problems(_base_torque_problems(cfg, params, roads, path))
    return Suite(cfg, path)


def _base_torque_problems(cfg: SuiteConfig, params, roads: dict, path: Path) -> Iterator[ConfigProblem]:
    """A scenario starts in quasi-static equilibrium at its base torque on its first road: the
    largest base torque must have one at every drawn mass and speed on every road (the torque
    a road carries grows with the mass and falls with the drag: the corners bound it)."""
    carried = min(
        (quasi_static_torque_range_nm(speed, roads[road].tyre, dataclasses.replace(params, mass_kg=mass))[1],
         road, mass, speed)
        for road in cfg.roads for mass in (cfg.mass_kg.min, cfg.mass_kg.max)
        for speed in (cfg.initial_speed_m_s.min, cfg.initial_speed_m_s.max))
    high_nm, road, mass, speed = carried
    if cfg.base_torque_nm.max > high_nm:
        yield ConfigProblem(path, "base_torque_nm.max", (
            f"{cfg.base_torque_nm.max:g} Nm has no quasi-static start on {road} at {speed:g} m/s with {mass:g} kg "
            f"(it carries at most {high_nm:.1f} Nm there): give at most that"))


def _torque_for_friction(mu: float, mass_kg: float, params) -> float:
    """The engine torque that asks a driven wheel for ``mu`` at rest: i Te / 2 = r mu Fz."""
    fz = mass_kg * params.gravity_m_s2 / 4.0
    return 2.0 * params.wheel_radius_m * mu * fz / params.gear_ratio


def draw_scenario(suite: Suite, index: int) -> dict:
    """Scenario ``index`` of the suite as the dict of a scenario file (deterministic in the
    suite's seed and ``index``, independent of the other scenarios)."""
    cfg = suite.config
    rng = np.random.default_rng([cfg.seed, index])
    params = load_vehicle(suite.source.parent / cfg.vehicle_file)
    roads = load_roads(suite.source.parent / cfg.roads_file)
    mass = round(cfg.mass_kg.draw(rng), 1)
    base = round(cfg.base_torque_nm.draw(rng), 1)
    n_cycles = int(rng.integers(cfg.cycles[0], cfg.cycles[1] + 1))
    # road of each cycle: never the same twice in a row
    order = [str(rng.choice(cfg.roads))]
    for _ in range(n_cycles - 1):
        order.append(str(rng.choice([r for r in cfg.roads if r != order[-1]])))

    events: list[dict] = []
    changes: list[dict] = [{"road": order[0], "from_s": 0.0}]
    t = 0.0
    during: list[bool] = []
    for k, road in enumerate(order):
        t += cfg.gap_s.draw(rng) + (cfg.lead_s if k == 0 else 0.0)
        # the weakest road this tip-in may meet: its own and, if the road changes during it, the next
        peak_mu = min(roads[r].tyre.friction(roads[r].tyre.peak_slip()) for r in order[k:k + 2])
        mu = min(cfg.peak_friction.draw(rng), cfg.max_friction_share * peak_mu)
        peak = round(max(_torque_for_friction(mu, mass, params), base + 10.0), 1)
        kind, duration = cfg.tip_in.draw(rng)
        tip_at = round(t, 3)
        events.append({"kind": kind, "at_s": tip_at, "to_nm": peak, **({"duration_s": duration} if duration else {})})
        t = tip_at + duration + cfg.hold_s.draw(rng)
        if k + 1 < len(order):
            mid = bool(rng.random() < cfg.change_during_tip_in)
            during.append(mid)
            if mid:
                changes.append({"road": order[k + 1],
                                "from_s": round(tip_at + cfg.change_after_tip_in_s.draw(rng), 3)})
        kind, duration = cfg.tip_out.draw(rng)
        out_at = round(t, 3)
        events.append({"kind": kind, "at_s": out_at, "to_nm": base, **({"duration_s": duration} if duration else {})})
        t = out_at + duration
        if k + 1 < len(order) and not during[-1]:
            changes.append({"road": order[k + 1], "from_s": round(t + 0.05, 3)})
    duration_s = round(t + cfg.tail_s, 2)
    initial_speed = round(cfg.initial_speed_m_s.draw(rng), 2)
    relative = Path("..")   # the scenario lives one level below the suite description
    name = f"{cfg.name}-{index:02d}"
    text_order = " -> ".join(order)
    mid_note = f", {sum(during)} road change(s) during a tip-in" if any(during) else ""
    return {
        "name": name,
        "description": f"suite {cfg.name} #{index}: {text_order}; {mass:.0f} kg, {initial_speed} m/s, "
                       f"{base}-{max(e['to_nm'] for e in events)} Nm{mid_note}",
        "duration_s": duration_s,
        "plant_step_s": 0.0005,
        "initial_speed_m_s": initial_speed,
        "initial_torque_nm": base,
        "vehicle_file": str(relative / cfg.vehicle_file),
        "vehicle": {"mass_kg": mass},
        "roads_file": str(relative / cfg.roads_file),
        "road_sequence": changes,
        "demand": {"initial_nm": base, "events": events},
        "noise": {"enabled": True, "seed": cfg.noise_seed_base + index},
    }


def render(suite: Suite, index: int) -> str:
    header = (f"# Generated by `antishuffle suite generate` from {suite.source.name} (seed {suite.config.seed});\n"
              f"# edit the suite description, not this file.\n")
    return header + tomli_w.dumps(draw_scenario(suite, index))


def generate(suite: Suite) -> list[Path]:
    """Write every scenario file of the suite (and remove stale ones); returns the paths.

    The files are written and loaded in a folder beside the suite's (the same depth, so
    their relative paths hold) and moved into place only when every one loads: a draw that
    load_suite's checks let through leaves no invalid file and keeps the old ones."""
    out = suite.directory
    staging = out.with_name(f".{out.name}.generating")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        names = []
        for index in range(suite.config.count):
            name = f"{suite.config.name}-{index:02d}.toml"
            (staging / name).write_text(render(suite, index))
            try:
                load_scenario(staging / name)   # a generated file must load like any other scenario
            except ConfigError as exc:
                first = exc.problems[0]
                raise ConfigError(suite.source, "", f"scenario {index} it generates does not load ({first.key}: "
                                                    f"{first.reason}); narrow the distributions") from None
            names.append(name)
        out.mkdir(parents=True, exist_ok=True)
        for name in names:
            os.replace(staging / name, out / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    paths = [out / name for name in names]
    for stale in sorted(set(out.glob("*.toml")) - set(paths)):
        stale.unlink()
    return paths


def check(suite: Suite) -> list[str]:
    """Differences between the suite's files and what its description generates (empty: none)."""
    problems = []
    expected = {suite.directory / f"{suite.config.name}-{k:02d}.toml": k for k in range(suite.config.count)}
    for path, index in expected.items():
        if not path.exists():
            problems.append(f"{path}: missing")
        elif path.read_text() != render(suite, index):
            problems.append(f"{path}: differs from what {suite.source.name} generates")
    for extra in sorted(set(suite.directory.glob("*.toml")) - set(expected)):
        problems.append(f"{extra}: not part of the suite")
    return problems


def summary(suite: Suite) -> dict:
    """What the suite covers: scenarios, simulated seconds, segments per road, road changes
    (and how many fall during a tip-in), shapes, masses."""
    segments: dict[str, int] = {}
    shapes: dict[str, int] = {}
    total_s, changes, mid = 0.0, 0, 0
    masses = []
    for path in suite.scenario_paths():
        sc = load_scenario(path)
        total_s += sc.duration_s
        masses.append(sc.params.mass_kg)
        for road in sc.schedule.road_ids:
            segments[road] = segments.get(road, 0) + 1
        tips = sc.demand.tip_ins_s()
        for start in sc.schedule.starts[1:]:
            changes += 1
            mid += any(tip < start < tip + 1.0 for tip in tips)
        for event in sc.demand.events:
            shapes[event.kind] = shapes.get(event.kind, 0) + 1
    return {"suite": suite.config.name, "scenarios": suite.config.count, "simulated_s": round(total_s, 2),
            "segments_per_road": segments, "road_changes": changes, "changes_during_tip_in": mid,
            "event_shapes": shapes, "mass_kg": [min(masses), max(masses)] if masses else None}



# -- the subcommand ---------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=("generate", "check", "summary"),
                        help="generate: write the scenario files; check: compare them with what the "
                             "description generates (exit 1 on a difference); summary: what the suite covers")
    parser.add_argument("suite", nargs="+", help="suite name in config/suites (train, test) or a path to its description")


def run(args: argparse.Namespace) -> int:
    status = 0
    for name in args.suite:
        suite = load_suite(name)
        if args.action == "generate":
            paths = generate(suite)
            print(f"{suite.config.name}: {len(paths)} scenarios in {suite.directory}")
        elif args.action == "check":
            problems = check(suite)
            for problem in problems:
                print(problem, file=sys.stderr)
            print(f"{suite.config.name}: " + ("up to date" if not problems else f"{len(problems)} difference(s); "
                                              f"run: antishuffle suite generate {name}"))
            status |= bool(problems)
        else:
            print(json.dumps(summary(suite), indent=1))
    return status
