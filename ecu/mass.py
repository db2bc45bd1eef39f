"""Online estimate of the vehicle mass (not in the paper): the ECU's model follows the load.

The rigid-driveline reference (operating_point.py) accelerates with the model's mass M.  A car
heavier or lighter than the model accelerates differently under the same torque, and the LQ
tracker then holds it to the model's trajectory with a steady compensation: measured on
``paper``, 70 kg off the model costs 0.1-0.35 m/s of speed tracking, 270 kg up to 1.5 m/s.

The vehicle row of eq. 1, M x4' = 2 Fx - 0.5 cd Ac rho x4|x4| - M (cr1 + cr2 x4), gives

    x4' + cr1 + cr2 x4  =  (1 / M) (2 Fx - F_drag(x4))

with Fx from the momentum balance of ecu.friction (no mass in it) and x4' the vehicle's mean
acceleration over the same period, both through the same filter.  Least squares on this form
estimates theta = 1 / M with the force as the regressor: the differentiated speed, the noisy
quantity, is the observation, where least squares stays unbiased (as the regressor it would
bias the estimate toward zero).  The scalar RLS of eq. 18 (ecu.rls) does it, with a
forgetting factor near 1: a load changes seldom.  Grade would read as mass here (the
plant has none).
"""

from __future__ import annotations

from dataclasses import dataclass

from antishuffle.physics import VehicleParams
from antishuffle.physics.driveline import aero_drag_n
from ecu.friction import FrictionSample
from ecu.rls import RlsState, rls_update


@dataclass(frozen=True, slots=True)
class MassTracking:
    """The estimate and the mass the ECU's model uses (it follows the estimate in steps)."""

    state: RlsState        # theta = 1 / M and its covariance
    applied_kg: float


def initial_state(model_mass_kg: float, initial_sigma_rel: float) -> RlsState:
    """theta = 1 / M of the model, with a prior standard deviation of ``initial_sigma_rel`` x theta."""
    theta = 1.0 / model_mass_kg
    return RlsState(slope=theta, covariance=(initial_sigma_rel * theta) ** 2)


def max_covariance(model_mass_kg: float, max_sigma_rel: float) -> float:
    """The cap on P (eq. 18) that keeps the estimate's uncertainty below ``max_sigma_rel`` of 1 / M
    while nothing excites it."""
    return (max_sigma_rel / model_mass_kg) ** 2


def mass_update(state: RlsState, sample: FrictionSample, params: VehicleParams, forgetting: float,
                covariance_cap: float) -> RlsState:
    """One RLS step (eq. 18) of theta = 1 / M from a paired (force, acceleration) sample."""
    v = sample.vehicle_speed_m_s
    net_force_n = 2.0 * sample.tyre_force_n - aero_drag_n(v, params)
    specific_accel = sample.vehicle_accel_m_s2 + params.rolling_coeff + params.rolling_coeff_per_speed * v
    return rls_update(state, net_force_n, specific_accel, forgetting, covariance_cap)


def mass_estimate_kg(state: RlsState) -> float:
    return 1.0 / state.slope
