"""One 20 ms step of the adaptive receding-horizon LQ tracker (paper Fig. 5).

    inputs (bus signals) -> friction estimate -> RLS slope -> regime switch (Table I)
    -> operating point (rigid reference) -> Jacobian + ZOH -> Kalman update
    -> RHLQT first move -> output envelope -> Kalman prediction, reference advance

Modes: ``none`` (no compensation; estimators still run, for telemetry), ``alqt`` (weights
and road model follow the estimate), ``flqt-<regime>`` (one Table I set *and* its road model
held for the whole run: a controller designed for one road).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from antishuffle.physics import MagicFormula
from antishuffle.physics.driveline import derivative, slip_ratio
from ecu.config import EcuSettings
from ecu.envelope import TorqueEnvelope
from ecu.friction import FrictionEstimator
from ecu.kalman import measurement_update, time_update
from ecu.linearize import input_matrix, jacobian, output_matrix, zero_order_hold
from ecu.operating_point import RigidReference
from ecu.regimes import NO_COMPENSATION, Regime, SwitchState, classify, next_regime
from ecu.rhlqt import first_move
from ecu.rls import RlsState, rls_update

MODE_NONE = "none"
MODE_ADAPTIVE = "alqt"
FIXED_PREFIX = "flqt-"

# Measured outputs of the estimator: engine speed, driven-wheel speed, vehicle speed.
_MEASURED = np.array([[1.0, 0.0, 0.0, 0.0],
                      [0.0, 1.0, 0.0, 0.0],
                      [0.0, 0.0, 0.0, 1.0]])


def available_modes(settings: EcuSettings) -> list[str]:
    return [MODE_NONE, *(FIXED_PREFIX + r.name for r in settings.regimes), MODE_ADAPTIVE]


@dataclass(frozen=True, slots=True)
class EcuInputs:
    """What the bus carries, in SI units."""

    engine_speed_rad_s: float
    wheel_speed_rad_s: float     # mean of the driven wheels
    vehicle_speed_m_s: float     # r times the mean of the non-driven wheels
    demand_torque_nm: float      # the driver's demand u0


@dataclass(frozen=True, slots=True)
class EcuOutput:
    compensation_nm: float       # du, to be added to the demand by the engine module
    active: bool                 # a weight set is active and inputs are valid
    regime: str                  # active Table I row, or "none"
    slope_estimate: float        # tangent d mu / d s estimate (what the switch uses)
    secant_estimate: float       # RLS theta: mu / s through the origin
    estimated_state: tuple[float, float, float, float]   # x-hat: x1, x2, x3, x4
    operating_state: tuple[float, float, float, float]   # x0 from the rigid reference
    numeric_fault: bool          # a non-finite value was caught this cycle; estimator reset


class AntiShuffleController:
    def __init__(self, settings: EcuSettings, mode: str) -> None:
        if mode not in available_modes(settings):
            raise ValueError(f"unknown controller mode '{mode}' (known: {', '.join(available_modes(settings))})")
        self.settings = settings
        self.mode = mode
        p = settings.params
        self._dt_s = settings.period_s
        self._b = input_matrix(p)
        self._c_cost = output_matrix(p)
        self._envelope = TorqueEnvelope(settings.envelope.max_abs_nm, settings.envelope.max_rate_nm_s)
        self._friction = FrictionEstimator(p, self._dt_s, settings.friction_filter_time_constant_s)
        self._reference = RigidReference(p, settings.speed_anchor_time_constant_s,
                                         settings.reference_substeps)
        fixed = mode[len(FIXED_PREFIX):] if mode.startswith(FIXED_PREFIX) else None
        self._fixed_regime: Regime | None = settings.regime(fixed) if fixed else None
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything: the next step re-initializes from its measurements."""
        s = self.settings
        self._rls = RlsState(slope=s.rls.initial_slope, covariance=s.rls.initial_covariance)
        start = (self._fixed_regime.name if self._fixed_regime
                 else classify(s.rls.initial_slope, s.regimes))
        self._switch = SwitchState(active=start)
        self._road_model_id = self._regime_road(start)
        self._compensation_nm = 0.0
        self._previous_demand_nm = 0.0
        self._initialized = False
        self._friction.reset()

    def _regime_road(self, name: str) -> str:
        if name == NO_COMPENSATION:
            return self.settings.regimes[-1].road_model
        return self.settings.regime(name).road_model

    def _initialize(self, inputs: EcuInputs, road: MagicFormula) -> None:
        self._reference.reset(inputs.wheel_speed_rad_s, inputs.vehicle_speed_m_s)
        x0 = self._reference.operating_point(inputs.demand_torque_nm, road)
        self._x_prior = np.array([inputs.engine_speed_rad_s, inputs.wheel_speed_rad_s,
                                  x0.shaft_twist_rad, inputs.vehicle_speed_m_s])
        self._s_prior = self.settings.initial_cov.copy()
        self._previous_demand_nm = inputs.demand_torque_nm
        self._friction.reset()
        self._initialized = True

    # -- the 20 ms step ---------------------------------------------------------------------
    def step(self, inputs: EcuInputs | None, inputs_valid: bool = True) -> EcuOutput:
        """One control period.  With no inputs, ``inputs_valid`` False (stale or invalid
        frames) or a non-finite input, the compensation ramps to zero within the rate limit
        and the estimator re-initializes once valid inputs return."""
        if inputs is None or not inputs_valid or not _finite(inputs):
            self._initialized = False
            return self._safe_output(numeric_fault=False)
        try:
            return self._control_step(inputs)
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError, OverflowError):
            self._initialized = False
            return self._safe_output(numeric_fault=True)

    def _control_step(self, inputs: EcuInputs) -> EcuOutput:
        s = self.settings
        p = s.params
        road = s.roads[self._road_model_id].tyre
        if not self._initialized:
            self._initialize(inputs, road)

        # Road estimate: tyre force over the last period -> RLS on the secant (eq. 17-19).
        applied_nm = self._previous_demand_nm + self._compensation_nm
        sample = self._friction.update(inputs.engine_speed_rad_s, inputs.wheel_speed_rad_s,
                                       inputs.vehicle_speed_m_s, applied_nm)
        if (sample is not None and sample.slip > s.rls.min_slip
                and inputs.wheel_speed_rad_s > s.rls.min_wheel_speed_rad_s):
            # Eq. 17 divided by its regressor (weights 1/phi^2): every period counts alike,
            # so forgetting acts on time.  With phi = slip the high-slip samples of the last
            # tip-in outweigh a whole low-torque stretch on a new road twenty to one.
            updated = rls_update(self._rls, 1.0, sample.friction / sample.slip, s.rls.forgetting,
                                 s.rls.max_covariance)
            low, high = s.rls.slope_bounds
            self._rls = RlsState(min(max(updated.slope, low), high), updated.covariance)

        operating_slip = slip_ratio(*self._reference.state, p.wheel_radius_m)
        slope_estimate = _tangent_from_secant(self._rls.slope, road, operating_slip)

        # Adaptive switch (Table I); a fixed controller keeps its regime and road model.
        # In mode "none" the switch still runs: telemetry shows what the ECU would choose.
        if self._fixed_regime is None:
            self._switch = next_regime(self._switch, slope_estimate, self._dt_s, s.regimes,
                                       s.switch.hysteresis, s.switch.dwell_s)
            if self._switch.active != NO_COMPENSATION:
                new_road_id = self._regime_road(self._switch.active)
                if new_road_id != self._road_model_id:
                    self._reference.rebase_road(road, s.roads[new_road_id].tyre)
                    self._road_model_id = new_road_id
                    road = s.roads[new_road_id].tyre
        regime_name = self._switch.active
        model_slope = (road.slope(operating_slip) if self._fixed_regime is not None
                       else slope_estimate)

        # Linearize at the moving operating point (eq. 3) and discretize (eq. 5).
        u0 = inputs.demand_torque_nm
        x0_state = self._reference.operating_point(u0, road)
        x0 = np.asarray(x0_state)
        a = jacobian(x0_state.wheel_speed_rad_s, x0_state.vehicle_speed_m_s, model_slope, p)
        ad, bd, gamma = zero_order_hold(a, self._b, self._dt_s)

        # Kalman measurement update with this period's frames (eq. 12-15).
        y = np.array([inputs.engine_speed_rad_s, inputs.wheel_speed_rad_s, inputs.vehicle_speed_m_s])
        x_hat, s_post = measurement_update(self._x_prior, self._s_prior, y, _MEASURED,
                                           s.measurement_cov)

        # RHLQT first move with dr = 0 (eq. 8-11), then the envelope.
        controlling = self.mode != MODE_NONE and regime_name != NO_COMPENSATION
        requested = 0.0
        if controlling:
            regime = s.regime(regime_name)
            move = first_move(ad, bd, self._c_cost, regime.output_weight, regime.input_weight,
                              regime.terminal_weight, s.horizon_steps)
            requested = float(-(move.feedback @ (x_hat - x0))[0] + move.feedforward_nm[0])
        if not math.isfinite(requested) or not np.all(np.isfinite(x_hat)):
            raise ValueError("non-finite estimate or command")
        self._compensation_nm = self._envelope.limit(requested, self._compensation_nm, self._dt_s)

        # Prediction to the next period, with the operating point's drift Gamma f(x0, u0).
        drift = np.asarray(derivative(x0_state, u0, road, p))
        self._x_prior, self._s_prior = time_update(
            x_hat, s_post, x0, ad, bd, gamma, drift, np.array([self._compensation_nm]), s.process_cov)
        self._reference.advance(u0, road, self._dt_s, float(x_hat[3]))
        self._previous_demand_nm = u0

        return EcuOutput(
            compensation_nm=self._compensation_nm,
            active=controlling,
            regime=regime_name,
            slope_estimate=slope_estimate,
            secant_estimate=self._rls.slope,
            estimated_state=tuple(float(v) for v in x_hat),
            operating_state=tuple(float(v) for v in x0),
            numeric_fault=False,
        )

    def _safe_output(self, numeric_fault: bool) -> EcuOutput:
        self._compensation_nm = self._envelope.limit(0.0, self._compensation_nm, self._dt_s)
        nan4 = (math.nan,) * 4
        return EcuOutput(
            compensation_nm=self._compensation_nm,
            active=False,
            regime=self._switch.active,
            slope_estimate=math.nan,
            secant_estimate=self._rls.slope,
            estimated_state=nan4,
            operating_state=nan4,
            numeric_fault=numeric_fault,
        )


def _finite(inputs: EcuInputs) -> bool:
    return all(math.isfinite(v) for v in (inputs.engine_speed_rad_s, inputs.wheel_speed_rad_s,
                                           inputs.vehicle_speed_m_s, inputs.demand_torque_nm))


def _tangent_from_secant(secant: float, road: MagicFormula, slip: float) -> float:
    """Tangent estimate: the RLS secant times the road model's tangent/secant ratio at the
    operating slip.  Exact when the road is the modelled one; in the linear region (small
    slip) the ratio is 1 and the model does not matter."""
    if slip < 1e-4:
        return secant
    model_secant = road.friction(slip) / slip
    return secant * road.slope(slip) / model_secant
