"""Fixtures shared by the closed-loop core tests: the shipped settings and scenario, the
paper's operating points and their linearizations, and one BLAS thread for the session.

Fixtures rather than importable helpers, so that these tests do not depend on how pytest
puts test directories on ``sys.path`` (as in tests/bus).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from antishuffle.physics import MagicFormula, VehicleParams
from antishuffle.physics.driveline import DrivelineState, quasi_static_state, slip_ratio
from ecu.config import EcuSettings
from ecu.linearize import input_matrix, jacobian, output_matrix, zero_order_hold
from ecu.regimes import Regime
from plant_sim.scenario import Scenario, load_scenario

ROAD_IDS = ("dry", "wet", "cobble")

# Vehicle speed at each road's tip-in in the `paper` scenario, open loop (measured 5.02, 9.22
# and 12.71 m/s).  The operating point is the quasi-static state at the 90 Nm of the tip-in.
PAPER_TIP_IN_SPEED_M_S = {"dry": 5.0, "wet": 9.2, "cobble": 12.7}
PAPER_TIP_IN_TORQUE_NM = 90.0


@pytest.fixture(scope="session")
def params(settings: EcuSettings) -> VehicleParams:
    return settings.params


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    return load_scenario("paper")


@pytest.fixture(scope="session")
def tyres(settings: EcuSettings) -> dict[str, MagicFormula]:
    return {road_id: road.tyre for road_id, road in settings.roads.items()}


@dataclass(frozen=True)
class LinearModel:
    """Eq. 3 at one operating point and its ZOH discretization (eq. 5), Ts = 20 ms."""

    road_id: str
    state: DrivelineState
    slip: float
    slope: float
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray          # the 3 outputs of eq. 1 (LQ cost)
    ad: np.ndarray
    bd: np.ndarray
    gamma: np.ndarray
    regime: Regime         # the Table I row designed for this road


@pytest.fixture(scope="session")
def paper_model(settings: EcuSettings, tyres: dict[str, MagicFormula]) -> Callable[[str], LinearModel]:
    """``paper_model(road_id)``: the linearization at that road's tip-in operating point."""
    p = settings.params
    cache: dict[str, LinearModel] = {}

    def build(road_id: str) -> LinearModel:
        if road_id not in cache:
            tyre = tyres[road_id]
            x0 = quasi_static_state(PAPER_TIP_IN_SPEED_M_S[road_id], PAPER_TIP_IN_TORQUE_NM, tyre, p)
            slip = slip_ratio(x0.wheel_speed_rad_s, x0.vehicle_speed_m_s, p.wheel_radius_m)
            slope = tyre.slope(slip)
            a = jacobian(x0.wheel_speed_rad_s, x0.vehicle_speed_m_s, slope, p)
            b = input_matrix(p)
            ad, bd, gamma = zero_order_hold(a, b, settings.period_s)
            regime = next(r for r in settings.regimes if r.road_model == road_id)
            cache[road_id] = LinearModel(road_id, x0, slip, slope, a, b, output_matrix(p),
                                         ad, bd, gamma, regime)
        return cache[road_id]

    return build
