"""Engine and wheel-speed sensors as the plant puts them on the bus (docs/plant-spec.md)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from antishuffle.physics import VehicleParams
from antishuffle.physics.driveline import DrivelineState
from plant_sim.scenario import Scenario


@dataclass(frozen=True, slots=True)
class SensorReadings:
    engine_speed_rad_s: float
    wheel_speed_fl_rad_s: float   # front axle: the driven wheels
    wheel_speed_fr_rad_s: float
    wheel_speed_rl_rad_s: float   # rear axle: non-driven, they read v / r
    wheel_speed_rr_rad_s: float

    @property
    def driven_wheel_speed_rad_s(self) -> float:
        return 0.5 * (self.wheel_speed_fl_rad_s + self.wheel_speed_fr_rad_s)

    def vehicle_speed_m_s(self, wheel_radius_m: float) -> float:
        """Vehicle speed from the non-driven wheels (which do not slip)."""
        return 0.5 * wheel_radius_m * (self.wheel_speed_rl_rad_s + self.wheel_speed_rr_rad_s)


class SensorModel:
    """Gaussian white noise with a seed: every run with the same seed reads the same noise."""

    def __init__(self, params: VehicleParams, engine_sigma_rad_s: float, wheel_sigma_rad_s: float,
                 seed: int, enabled: bool = True) -> None:
        self._r = params.wheel_radius_m
        self._sigmas = np.array([engine_sigma_rad_s] + [wheel_sigma_rad_s] * 4) * float(enabled)
        self._rng = np.random.default_rng(seed)

    def read(self, state: DrivelineState) -> SensorReadings:
        noise = self._rng.standard_normal(5) * self._sigmas
        w = state.wheel_speed_rad_s
        rolling = state.vehicle_speed_m_s / self._r
        return SensorReadings(state.engine_speed_rad_s + noise[0], w + noise[1], w + noise[2],
                              rolling + noise[3], rolling + noise[4])

    def noise_block(self, n_readings: int) -> np.ndarray:
        """The noise of the next ``n_readings`` readings in one draw, one row each (columns:
        engine, FL, FR, RL, RR): the same numbers ``read`` would add, for a compiled loop."""
        return self._rng.standard_normal((n_readings, 5)) * self._sigmas


def sensor_model(scenario: Scenario, seed: int | None = None, noise: bool | None = None) -> SensorModel:
    """The scenario's sensors, with ``seed`` and ``noise`` overriding its noise section."""
    n = scenario.noise
    return SensorModel(scenario.params, n.engine_speed_sigma_rad_s, n.wheel_speed_sigma_rad_s,
                       seed=n.seed if seed is None else seed, enabled=n.enabled if noise is None else noise)


def seed_argument(text: str) -> int:
    """argparse ``type`` of ``--seed``: a whole number >= 0 (numpy's generators take no
    negative seed; the scenario's ``noise.seed`` has the same rule)."""
    try:
        seed = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if seed < 0:
        raise argparse.ArgumentTypeError(f"{seed}: a noise seed is a whole number >= 0")
    return seed
