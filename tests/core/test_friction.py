"""The tyre-force estimate that feeds the RLS (ecu.friction): fed noise-free plant samples at the
ECU period, under a constant torque (quasi-steady: the plant starts in quasi-static
equilibrium and stays there), it returns the true (slip, mu = Fx / Fz) of the plant."""

from __future__ import annotations

import dataclasses

import pytest

from antishuffle.physics.driveline import slip_ratio
from ecu.friction import FrictionEstimator
from plant_sim.plant import Plant
from plant_sim.scenario import DemandProfile, RoadSchedule

PERIODS = 50           # 1 s of samples


def _constant_torque_run(scenario, settings, road_id: str, torque_nm: float, torque_fed_nm: float):
    sc = dataclasses.replace(scenario, initial_speed_m_s=8.0, initial_torque_nm=torque_nm,
                             demand=DemandProfile(torque_nm, ()),
                             schedule=RoadSchedule((road_id,), (0.0,), False))
    p = sc.params
    tyre = sc.roads[road_id].tyre
    plant = Plant(sc)
    estimator = FrictionEstimator(p, settings.period_s, settings.friction_filter_time_constant_s)
    per_period = round(settings.period_s / sc.plant_step_s)
    pairs = []
    for k in range(PERIODS):
        x = plant.state
        sample = estimator.update(x.engine_speed_rad_s, x.wheel_speed_rad_s, x.vehicle_speed_m_s,
                                  torque_fed_nm)
        if k == 0:
            assert sample is None          # needs two samples
        else:
            true_slip = slip_ratio(x.wheel_speed_rad_s, x.vehicle_speed_m_s, p.wheel_radius_m)
            pairs.append((sample, true_slip, tyre.friction(true_slip)))
        for _ in range(per_period):
            plant.step(0.0)
    return pairs


@pytest.mark.parametrize("torque_nm", [30.0, 120.0])
@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
def test_recovers_the_true_friction_at_the_true_slip(road_id, torque_nm, scenario, settings):
    pairs = _constant_torque_run(scenario, settings, road_id, torque_nm, torque_nm)
    for sample, true_slip, true_mu in pairs:
        assert sample.friction == pytest.approx(true_mu, rel=2e-4)
        assert sample.slip == pytest.approx(true_slip, rel=2e-4)
    assert pairs[-1][2] > 0.1          # a real traction force, not a trivial zero


def test_the_estimate_depends_on_the_applied_torque(scenario, settings):
    """10 Nm more engine torque than was applied reads as (i/2) 10 Nm / (r Fz) ~ 0.066 more mu."""
    p = scenario.params
    pairs = _constant_torque_run(scenario, settings, "wet", 60.0, 70.0)
    expected_bias = 0.5 * p.gear_ratio * 10.0 / (p.wheel_radius_m * p.normal_load_n)
    sample, _, true_mu = pairs[-1]
    assert sample.friction - true_mu == pytest.approx(expected_bias, rel=1e-2)
