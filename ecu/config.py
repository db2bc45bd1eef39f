"""Schema of config/ecu.toml and the runtime settings built from it.

Validated once, at load; the 20 ms step then only reads plain numbers and arrays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from antishuffle.config.loader import ConfigError, ConfigProblem, load_referenced, read_toml, validate_model
from antishuffle.config.physics import Road, load_roads, load_vehicle
from antishuffle.config.schema import KeyPath, StrictModel, raise_key_problems
from antishuffle.errors import raise_problems
from antishuffle.physics import VehicleParams
from ecu import DT_ECU_S
from ecu.envelope import MIN_RAMP_OUT_S
from ecu.regimes import NO_COMPENSATION, Regime
from ecu.weights import as_weight_matrix, weight_problem

OUTPUT_NAMES = ("engine_speed_at_wheel", "wheel_speed", "twist_rate")  # rows of C (eq. 1)


class RegimeEntry(StrictModel):
    name: str = Field(min_length=1)
    road_model: str = Field(min_length=1)
    min_slope: float = Field(gt=0.0)
    F: list = Field(description="terminal weight on the 3 outputs of eq. 1")
    Q: list = Field(description="stage weight on the 3 outputs of eq. 1")
    R: float = Field(description="weight on the compensation torque [1/Nm^2]")

    @field_validator("F", "Q")
    @classmethod
    def _psd(cls, value: list, info) -> list:
        problem = weight_problem(as_weight_matrix(value, info.field_name))
        if problem:
            raise ValueError(f"{info.field_name} {problem}")
        return value

    @field_validator("R")
    @classmethod
    def _positive_definite(cls, value: float) -> float:
        if not value > 0.0:
            raise ValueError(f"R must be positive definite (R > 0), got {value}")
        return value

    @field_validator("name")
    @classmethod
    def _not_reserved(cls, value: str) -> str:
        if value == NO_COMPENSATION:
            raise ValueError(f"'{NO_COMPENSATION}' is reserved for the band below the lowest regime")
        return value


class ControllerSection(StrictModel):
    period_s: float = Field(DT_ECU_S, gt=0.0, le=0.1)
    horizon_steps: int = Field(ge=1, le=500)
    vehicle_file: str = "vehicle.toml"
    roads_file: str = "roads.toml"


class ReferenceSection(StrictModel):
    speed_anchor_time_constant_s: float = Field(ge=0.0)
    substeps: int = Field(2, ge=1, le=100)


class StateSigmas(StrictModel):
    engine_speed_rad_s: float = Field(gt=0.0)
    wheel_speed_rad_s: float = Field(gt=0.0)
    shaft_twist_rad: float = Field(gt=0.0)
    vehicle_speed_m_s: float = Field(gt=0.0)

    def variances(self) -> np.ndarray:
        return np.diag(np.square([self.engine_speed_rad_s, self.wheel_speed_rad_s,
                                  self.shaft_twist_rad, self.vehicle_speed_m_s]))


class MeasurementSigmas(StrictModel):
    engine_speed_rad_s: float = Field(gt=0.0)
    wheel_speed_rad_s: float = Field(gt=0.0, description="mean of the driven wheels")
    vehicle_speed_m_s: float = Field(gt=0.0, description="from the non-driven wheels")

    def variances(self) -> np.ndarray:
        return np.diag(np.square([self.engine_speed_rad_s, self.wheel_speed_rad_s,
                                  self.vehicle_speed_m_s]))


class KalmanSection(StrictModel):
    measurement_sigma: MeasurementSigmas
    process_sigma: StateSigmas
    initial_sigma: StateSigmas


class FrictionSection(StrictModel):
    filter_time_constant_s: float = Field(gt=0.0)


class RlsSection(StrictModel):
    forgetting: float = Field(gt=0.0, le=1.0)
    initial_slope: float = Field(gt=0.0)
    initial_covariance: float = Field(gt=0.0)
    max_covariance: float = Field(gt=0.0)
    min_slip: float = Field(ge=0.0, lt=1.0, description="no update below this slip (no information)")
    min_wheel_speed_rad_s: float = Field(ge=0.0)
    slope_bounds: tuple[float, float] = Field(strict=False)  # a TOML array is a list

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        low, high = self.slope_bounds
        if not 0.0 <= low < high:
            yield ("slope_bounds",), f"must be [low, high] with 0 <= low < high, got {list(self.slope_bounds)}"
        if self.max_covariance < self.initial_covariance:
            yield ("max_covariance",), (f"max_covariance must be at least initial_covariance "
                                        f"({self.initial_covariance:g}), got {self.max_covariance:g}")


class MassEstimatorSection(StrictModel):
    """Online mass estimate (ecu/mass.py); off unless enabled (the paper's ECU has none)."""

    enabled: bool = False
    forgetting: float = Field(0.99, gt=0.0, le=1.0)   # memory ~2 s at 50 Hz
    initial_sigma_rel: float = Field(0.5, gt=0.0, le=1.0, description="prior uncertainty of 1 / M, relative")
    max_sigma_rel: float = Field(0.5, gt=0.0, le=2.0)
    min_speed_m_s: float = Field(1.0, ge=0.0)
    bounds_rel: tuple[float, float] = Field((0.6, 1.8), strict=False, description="of the model's mass")
    step_rel: float = Field(0.01, gt=0.0, lt=0.5, description="the model follows once the estimate moved this much")

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        low, high = self.bounds_rel
        if not 0.0 < low <= 1.0 <= high:
            yield ("bounds_rel",), f"must be [low, high] with 0 < low <= 1 <= high, got {list(self.bounds_rel)}"


class SwitchSection(StrictModel):
    hysteresis: float = Field(ge=0.0, lt=0.5, description="relative to each threshold")
    dwell_s: float = Field(ge=0.0)
    # the tyre curve that turns the RLS secant into the tangent (ecu/slope.py): the active
    # regime's road model (the paper's structure) or all roads, independent of the regime
    tangent_model: Literal["active", "all_roads"] = "active"


class EnvelopeSection(StrictModel):
    max_abs_nm: float = Field(gt=0.0, description="bound on |compensation|")
    max_rate_nm_s: float = Field(gt=0.0, description="bound on its change, per second")
    ramp_out_s: float = Field(ge=MIN_RAMP_OUT_S, le=1.0,
                              description="safe state and stop: time from full scale (max_abs_nm) to 0")


class EcuConfig(StrictModel):
    controller: ControllerSection
    reference: ReferenceSection
    kalman: KalmanSection
    friction_estimator: FrictionSection
    rls: RlsSection
    mass_estimator: MassEstimatorSection = MassEstimatorSection()
    switch: SwitchSection
    envelope: EnvelopeSection
    regimes: list[RegimeEntry] = Field(min_length=1)

    @field_validator("regimes")
    @classmethod
    def _distinct_regimes(cls, regimes: list[RegimeEntry]) -> list[RegimeEntry]:
        def repeats(values: list) -> Iterator[tuple[int, int]]:
            for index, value in enumerate(values):
                if value in values[:index]:
                    yield index, values.index(value)
        raise_key_problems("regimes", [
            *(((index, "name"), f"'{regimes[index].name}' is already the name of regimes[{first}]: names must "
                                f"be distinct") for index, first in repeats([r.name for r in regimes])),
            *(((index, "min_slope"), f"{regimes[index].min_slope:g} is already the threshold of regimes[{first}]: "
                                     f"thresholds must be distinct") for index, first in
              repeats([r.min_slope for r in regimes]))])
        return regimes


@dataclass(frozen=True)
class EcuSettings:
    """Everything the control step needs, as plain numbers and arrays."""

    source: Path
    params: VehicleParams
    roads: dict[str, Road]
    period_s: float
    horizon_steps: int
    regimes: tuple[Regime, ...]        # sorted by falling min_slope
    speed_anchor_time_constant_s: float
    reference_substeps: int
    measurement_cov: np.ndarray       # V, 3x3: engine speed, wheel speed, vehicle speed
    process_cov: np.ndarray           # W, 4x4 per period
    initial_cov: np.ndarray           # S0, 4x4
    friction_filter_time_constant_s: float
    rls: RlsSection
    switch: SwitchSection
    envelope: EnvelopeSection
    mass_estimator: MassEstimatorSection = MassEstimatorSection()

    def regime(self, name: str) -> Regime:
        for regime in self.regimes:
            if regime.name == name:
                return regime
        raise KeyError(name)


def _unknown_road_models(cfg: EcuConfig, roads: dict[str, Road], source: Path | str) -> list[ConfigProblem]:
    return [ConfigProblem(Path(source), f"regimes[{index}].road_model",
                          f"unknown road '{entry.road_model}' (known: {', '.join(sorted(roads))})")
            for index, entry in enumerate(cfg.regimes) if entry.road_model not in roads]


def build_regimes(cfg: EcuConfig, roads: dict[str, Road], source: Path | str) -> tuple[Regime, ...]:
    """The Table I rows of ``cfg`` as ``Regime`` objects, sorted by falling ``min_slope``;
    a road model that ``roads`` lacks is a ``ConfigError`` of ``source``."""
    problems = _unknown_road_models(cfg, roads, source)
    if problems:
        raise ConfigError.of(problems)
    regimes = []
    for entry in cfg.regimes:
        regimes.append(Regime(
            name=entry.name,
            road_model=entry.road_model,
            min_slope=entry.min_slope,
            terminal_weight=as_weight_matrix(entry.F, "F"),
            output_weight=as_weight_matrix(entry.Q, "Q"),
            input_weight=np.array([[entry.R]]),
        ))
    regimes.sort(key=lambda r: -r.min_slope)
    _check_threshold_order(cfg, regimes, roads, source)
    return tuple(regimes)


def _check_threshold_order(cfg: EcuConfig, regimes: list[Regime], roads: dict[str, Road],
                           source: Path | str) -> None:
    """Table I's thresholds keep the order of their road models: a regime with a higher
    threshold assumes a stiffer road (a larger slope at zero slip).  Otherwise a set meant
    for dry asphalt would act below the cobble band, where Table I says "no compensation"."""
    problems = []
    for upper, lower in zip(regimes, regimes[1:]):
        stiff_upper = roads[upper.road_model].tyre.slope(0.0)
        stiff_lower = roads[lower.road_model].tyre.slope(0.0)
        if stiff_upper < stiff_lower:
            index = next(i for i, entry in enumerate(cfg.regimes) if entry.name == lower.name)
            problems.append(ConfigProblem(
                Path(source), f"regimes[{index}].min_slope",
                f"threshold {lower.min_slope:g} of '{lower.name}' (road '{lower.road_model}', slope "
                f"{stiff_lower:.1f} at zero slip) is below {upper.min_slope:g} of '{upper.name}' (road "
                f"'{upper.road_model}', {stiff_upper:.1f}): thresholds must keep the order of their road models"))
    raise_problems(problems)


def load_ecu_settings(path: Path | str) -> EcuSettings:
    """Load config/ecu.toml (and the vehicle and roads files it names, relative to it)."""
    path = Path(path)
    return ecu_settings_from_data(read_toml(path), path)


def ecu_settings_from_data(data: dict, path: Path | str) -> EcuSettings:
    """The settings of the ECU configuration ``data`` (the contents of an ecu.toml, e.g. one a
    tuner built), as if read from ``path``: the vehicle and roads files it names are relative
    to it, and errors name it."""
    path = Path(path)
    cfg = validate_model(EcuConfig, data, path)
    problems: list[ConfigProblem] = []
    params = load_referenced(path, "controller.vehicle_file", cfg.controller.vehicle_file, load_vehicle, problems)
    roads = load_referenced(path, "controller.roads_file", cfg.controller.roads_file, load_roads, problems)
    if roads is not None:
        problems += _unknown_road_models(cfg, roads, path)
    if problems:
        raise ConfigError.of(problems)
    return EcuSettings(
        source=path,
        params=params,
        roads=roads,
        period_s=cfg.controller.period_s,
        horizon_steps=cfg.controller.horizon_steps,
        regimes=build_regimes(cfg, roads, path),
        speed_anchor_time_constant_s=cfg.reference.speed_anchor_time_constant_s,
        reference_substeps=cfg.reference.substeps,
        measurement_cov=cfg.kalman.measurement_sigma.variances(),
        process_cov=cfg.kalman.process_sigma.variances(),
        initial_cov=cfg.kalman.initial_sigma.variances(),
        friction_filter_time_constant_s=cfg.friction_estimator.filter_time_constant_s,
        rls=cfg.rls,
        switch=cfg.switch,
        envelope=cfg.envelope,
        mass_estimator=cfg.mass_estimator,
    )


def settings_from_config(cfg: EcuConfig, base: EcuSettings, source: Path | None = None) -> EcuSettings:
    """``base`` with every field that online calibration may change taken from the validated
    ``cfg`` (ecu/calibration/table.py lists them).

    The vehicle model, the roads, the period and the estimator structure stay those of
    ``base`` (they need a restart); the result is what ``load_ecu_settings`` builds from a
    file holding ``cfg`` (tested).
    """
    return dataclasses.replace(
        base,
        source=source or base.source,
        horizon_steps=cfg.controller.horizon_steps,
        regimes=build_regimes(cfg, base.roads, source or base.source),
        measurement_cov=cfg.kalman.measurement_sigma.variances(),
        process_cov=cfg.kalman.process_sigma.variances(),
        rls=cfg.rls,
        switch=cfg.switch,
        envelope=cfg.envelope,
        mass_estimator=cfg.mass_estimator,
    )
