"""Schemas of config/vehicle.toml and config/roads.toml."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pydantic import Field

from antishuffle.config.loader import ConfigError, ConfigProblem, load_model, validate_model
from antishuffle.config.schema import StrictModel
from antishuffle.physics import MagicFormula, VehicleParams

Positive = Field(gt=0.0)
NonNegative = Field(ge=0.0)


class VehicleConfig(StrictModel):
    """config/vehicle.toml: Table II of the paper plus the values of docs/plant-spec.md."""

    mass_kg: float = Positive
    drag_coefficient: float = NonNegative
    frontal_area_m2: float = NonNegative
    air_density_kg_m3: float = NonNegative
    rolling_coeff: float = NonNegative
    rolling_coeff_per_speed: float = NonNegative
    engine_inertia_kg_m2: float = Positive
    wheel_inertia_kg_m2: float = Positive
    shaft_stiffness_nm_rad: float = Positive
    shaft_damping_nm_s_rad: float = NonNegative
    gear_ratio: float = Positive
    wheel_radius_m: float = Positive
    engine_friction_nm_s_rad: float = NonNegative
    wheel_friction_nm_s_rad: float = NonNegative
    gravity_m_s2: float = Positive

    def params(self) -> VehicleParams:
        return VehicleParams(**self.model_dump())


class RoadEntry(StrictModel):
    name: str = Field(min_length=1, description="human-readable name, e.g. 'dry asphalt'")
    b: float = Positive
    c: float = Positive
    d: float = Positive
    e: float = Field(le=1.0)


class RoadsConfig(StrictModel):
    """config/roads.toml: ``[roads.<id>]`` tables of magic-formula coefficients."""

    roads: dict[str, RoadEntry] = Field(min_length=1)


@dataclass(frozen=True, slots=True)
class Road:
    """A road surface: an id used in config and results (``dry``), a display name, a tyre curve."""

    road_id: str
    name: str
    tyre: MagicFormula


def load_vehicle(path: Path | str, overrides: dict[str, float] | None = None,
                 overridden_in: Path | str | None = None) -> VehicleParams:
    """The vehicle file's parameters; ``overrides`` (keys of the vehicle file, from the file
    ``overridden_in``, e.g. a scenario's ``[vehicle]`` table) replace single values, validated
    as the vehicle file's own (an error names the overriding file and key)."""
    if not overrides:
        return load_model(VehicleConfig, path).params()
    base = load_model(VehicleConfig, path).model_dump()
    where = Path(overridden_in or path)
    unknown = [ConfigProblem(where, f"vehicle.{key}", f"unknown key (known: {', '.join(sorted(base))})")
               for key in sorted(set(overrides) - set(base))]
    if unknown:
        raise ConfigError.of(unknown)
    try:
        merged = validate_model(VehicleConfig, {**base, **overrides}, where)
    except ConfigError as exc:   # every problem, at the overriding key
        raise ConfigError.of(ConfigProblem(where, f"vehicle.{p.key}", p.reason) for p in exc.problems) from None
    return merged.params()


def load_roads(path: Path | str) -> dict[str, Road]:
    cfg = load_model(RoadsConfig, path)
    roads = {}
    for road_id, entry in cfg.roads.items():
        tyre = MagicFormula(b=entry.b, c=entry.c, d=entry.d, e=entry.e)
        if tyre.slope(0.0) <= 0.0:
            raise ConfigError(path, f"roads.{road_id}", "the tyre curve must rise at zero slip (b*c*d > 0)")
        roads[road_id] = Road(road_id=road_id, name=entry.name, tyre=tyre)
    return roads
