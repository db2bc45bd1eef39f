"""The online mass estimate (ecu/mass.py) and the model that follows it.

Known answer: samples built from eq. 1's vehicle row for a car of mass M give back M.
Closed loop: a car 19 % lighter or 20 % heavier than the ECU's model; with the estimate on,
the model's mass converges to the car's during the first tip-in, and the speed tracking that
the mismatch costs (the tracker holds the car to the model's trajectory) comes back.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import compute_metrics
from antishuffle.physics.driveline import aero_drag_n
from ecu.config import MassEstimatorSection
from ecu.controller import AntiShuffleController, EcuInputs
from ecu.friction import FrictionSample
from ecu.mass import initial_state, mass_estimate_kg, mass_update, max_covariance
from plant_sim.plant import Plant
from plant_sim.sensors import SensorModel


def _samples(params, mass_kg: float, rng: np.random.Generator, n: int, accel_noise: float):
    """Paired (force, acceleration) samples of a car of ``mass_kg`` at varying traction force."""
    out = []
    for k in range(n):
        v = 5.0 + 0.05 * k
        force_per_wheel = 400.0 + 1500.0 * (k % 7) / 6.0
        accel = (2.0 * force_per_wheel - aero_drag_n(v, params)) / mass_kg - params.rolling_coeff \
            - params.rolling_coeff_per_speed * v
        out.append(FrictionSample(slip=0.01, friction=0.3, tyre_force_n=force_per_wheel, vehicle_speed_m_s=v,
                                  vehicle_accel_m_s2=accel + accel_noise * rng.standard_normal()))
    return out


@pytest.mark.parametrize("true_mass", [1150.0, 1420.0, 1750.0])
def test_recovers_the_mass_from_eq1_samples(settings, true_mass):
    p = settings.params
    rng = np.random.default_rng(3)
    state = initial_state(p.mass_kg, 0.5)
    cap = max_covariance(p.mass_kg, 0.5)
    for sample in _samples(p, true_mass, rng, 2000, accel_noise=0.0):
        state = mass_update(state, sample, p, 0.995, cap)
    assert mass_estimate_kg(state) == pytest.approx(true_mass, rel=1e-6)
    # with the acceleration noise of the filtered speed sensors, within 1 %
    state = initial_state(p.mass_kg, 0.5)
    for sample in _samples(p, true_mass, rng, 500, accel_noise=0.1):
        state = mass_update(state, sample, p, 0.995, cap)
    assert mass_estimate_kg(state) == pytest.approx(true_mass, rel=0.01)


def _with_mass(scenario, mass_kg):
    return dataclasses.replace(scenario, params=dataclasses.replace(scenario.params, mass_kg=mass_kg))


def _estimating(settings):
    return dataclasses.replace(settings, mass_estimator=MassEstimatorSection(enabled=True))


def _model_masses(scenario, settings):
    """The model's mass after every ALQT step of a closed loop over ``scenario`` (seed 1)."""
    controller = AntiShuffleController(settings, "alqt")
    plant = Plant(scenario)
    sensors = SensorModel(scenario.params, 0.1, 0.02, seed=1)
    r = scenario.params.wheel_radius_m
    masses = []
    for _ in range(round(scenario.duration_s / settings.period_s)):
        reading = sensors.read(plant.state)
        out = controller.step(EcuInputs(reading.engine_speed_rad_s, reading.driven_wheel_speed_rad_s,
                                        reading.vehicle_speed_m_s(r), scenario.demand.torque_nm(plant.time_s)))
        masses.append(controller.model_mass_kg)
        plant.advance(40, out.compensation_nm)
    return masses


@pytest.mark.slow
@pytest.mark.parametrize("car_mass", [1150.0, 1700.0])
def test_the_model_follows_the_car_and_tracking_comes_back(settings, scenario, car_mass):
    car = _with_mass(scenario, car_mass)
    fixed = compute_metrics(run_closed_loop(car, settings, "alqt", seed=1), settings.regimes)
    est_settings = _estimating(settings)
    masses = _model_masses(car, est_settings)
    # one second after the first tip-in (0.3 s) the model's mass is the car's within 3 %
    assert masses[65] == pytest.approx(car_mass, rel=0.03)
    assert masses[-1] == pytest.approx(car_mass, rel=0.03)
    estimated = compute_metrics(run_closed_loop(car, est_settings, "alqt", seed=1), settings.regimes)
    for road in ("wet", "cobble"):
        # the fixed model costs 0.4-1.5 m/s here; the estimating one stays near the nominal car's 0.04
        assert fixed[road]["speed_err_rms"] > 0.3
        assert estimated[road]["speed_err_rms"] < 0.12, road


def test_off_by_default_and_exact_when_the_car_is_the_model(settings, scenario):
    assert not settings.mass_estimator.enabled
    masses = _model_masses(scenario, _estimating(settings))
    # the same car as the model: the estimate stays within 5 % (within 2 % once a tip-in has
    # excited it), the tracking as good as without
    error = np.abs(np.array(masses) / settings.params.mass_kg - 1.0)
    assert np.all(error < 0.05) and np.all(error[100:] < 0.02)
    est = compute_metrics(run_closed_loop(scenario, _estimating(settings), "alqt", seed=1), settings.regimes)
    plain = compute_metrics(run_closed_loop(scenario, settings, "alqt", seed=1), settings.regimes)
    for road in ("dry", "wet", "cobble"):
        assert est[road]["speed_err_rms"] < plain[road]["speed_err_rms"] + 0.01


def test_both_backends_agree_with_the_estimate_on(settings, scenario):
    car = _with_mass(scenario, 1250.0)
    s = _estimating(settings)
    ref = AntiShuffleController(s, "alqt", backend="reference")
    fast = AntiShuffleController(s, "alqt", backend="fast")
    plant = Plant(car)
    sensors = SensorModel(car.params, 0.1, 0.02, seed=4)
    r = car.params.wheel_radius_m
    for _ in range(150):   # 3 s: the first tip-in, while the model's mass moves
        reading = sensors.read(plant.state)
        inputs = EcuInputs(reading.engine_speed_rad_s, reading.driven_wheel_speed_rad_s,
                           reading.vehicle_speed_m_s(r), car.demand.torque_nm(plant.time_s))
        a, b = ref.step(inputs), fast.step(inputs)
        assert abs(a.compensation_nm - b.compensation_nm) < 1e-8 * settings.envelope.max_abs_nm
        assert ref.model_mass_kg == pytest.approx(fast.model_mass_kg, rel=1e-9)
        plant.advance(40, a.compensation_nm)
    assert ref.model_mass_kg < 1300.0     # it did move
