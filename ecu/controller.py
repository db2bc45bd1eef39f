"""One 20 ms step of the adaptive receding-horizon LQ tracker (paper Fig. 5).

    inputs (bus signals) -> friction estimate -> RLS slope -> regime switch (Table I)
    -> operating point (rigid reference) -> Jacobian + ZOH -> Kalman update
    -> RHLQT first move -> output envelope -> Kalman prediction, reference advance

Modes: ``none`` (no compensation; estimators still run, for telemetry), ``alqt`` (weights
and road model follow the estimate), ``flqt-<regime>`` (one Table I set *and* its road model
held for the whole run: a controller designed for one road).

Two backends compute the numerics from the operating point on: ``reference`` (the readable
numpy/scipy functions of linearize.py, kalman.py, rhlqt.py, operating_point.py) and ``fast``
(the same equations compiled with numba in ecu/_kernels.py, no allocation per step).  The
road estimate, the switch and the envelope's state are the same Python code for both.
``auto`` picks ``fast`` when numba is installed.  They agree to round-off at every step
(tests/core/test_kernels.py).  For the offline loop, which runs many periods without Python
in between, ``compiled_periods`` hands the whole step to ``ecu._kernels.ecu_period`` (the
estimators and the switch compiled too; the same trace bit for bit) and ``resume`` takes the
state back.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from antishuffle.physics import MagicFormula
from antishuffle.physics import _kernels as phys_kernels
from antishuffle.physics.driveline import RigidState, derivative, slip_ratio
from ecu import _kernels as kernels
from ecu.config import EcuSettings
from ecu.envelope import TorqueEnvelope
from ecu.friction import FrictionEstimator, FrictionState
from ecu.kalman import measurement_update, time_update
from ecu.linearize import input_matrix, jacobian, output_matrix, zero_order_hold
from ecu.mass import MassTracking, mass_estimate_kg, mass_update, max_covariance
from ecu.mass import initial_state as initial_mass_state
from ecu.operating_point import RigidReference
from ecu.regimes import NO_COMPENSATION, Regime, SwitchState, classify, next_regime
from ecu.rhlqt import first_move
from ecu.rls import RlsState, rls_update
from ecu.slope import tangent_from_secant, tangent_from_secant_all_roads

MODE_NONE = "none"
MODE_ADAPTIVE = "alqt"
FIXED_PREFIX = "flqt-"

# Measured outputs of the estimator: engine speed, driven-wheel speed, vehicle speed.
_MEASURED = np.array([[1.0, 0.0, 0.0, 0.0],
                      [0.0, 1.0, 0.0, 0.0],
                      [0.0, 0.0, 0.0, 1.0]])


BACKENDS = phys_kernels.BACKENDS


def resolve_backend(backend: str) -> str:
    """See ``antishuffle.physics._kernels.resolve_backend``."""
    return phys_kernels.resolve_backend(backend, "controller")


def available_modes(settings: EcuSettings) -> list[str]:
    return [MODE_NONE, *(FIXED_PREFIX + r.name for r in settings.regimes), MODE_ADAPTIVE]


@dataclass(frozen=True, slots=True)
class EcuInputs:
    """What the bus carries, in SI units."""

    engine_speed_rad_s: float
    wheel_speed_rad_s: float     # mean of the driven wheels
    vehicle_speed_m_s: float     # r times the mean of the non-driven wheels
    demand_torque_nm: float      # the driver's demand u0
    # The compensation the engine applied over the last period, as the engine reports it
    # (EMS_EngineData: ActualTorque - DriverDemandTorque); None: not reported this cycle, the
    # estimator then assumes its own last command was applied.
    applied_compensation_nm: float | None = None


@dataclass(frozen=True)
class ControllerState:
    """What a controller has learnt while it ran (``export_state``, ``with_state``): the
    estimate and its covariance, the road estimate, the switch, the reference, the last
    command.  Everything else a controller holds is derived from its settings when it is
    built (weights, limits, packed vectors, caches), so none of it is carried."""

    rls: RlsState
    switch: SwitchState
    road_model_id: str
    compensation_nm: float
    previous_demand_nm: float
    initialized: bool
    friction: FrictionState
    reference: RigidState | None
    x_prior: np.ndarray | None      # copies: the fast backend updates the live arrays in place
    s_prior: np.ndarray | None
    mass: MassTracking | None = None   # the mass estimate (ecu/mass.py) and the mass the model uses
    input_gain: np.ndarray | None = None   # Bd of the last prediction (corrects it to what was applied)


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
    applied_compensation_nm: float = math.nan   # what the estimator took as applied over the last period
    torque_measured: bool = False               # ... as the engine reported it (else: the own command)


@dataclass(frozen=True)
class CompiledPeriods:
    """A controller as ``ecu._kernels.ecu_period`` takes it (AntiShuffleController.compiled_periods):
    its state (est, state, x_prior, s_prior: updated in place by the kernel) and constants."""

    est: np.ndarray
    state: np.ndarray
    x_prior: np.ndarray
    s_prior: np.ndarray
    ecfg: np.ndarray
    min_slopes: np.ndarray
    regime_roads: np.ndarray
    tyres: np.ndarray
    weights: np.ndarray
    input_weights: np.ndarray
    initial_cov: np.ndarray
    consts: np.ndarray
    cfg: np.ndarray
    horizon_steps: int
    workspace: np.ndarray
    out: np.ndarray
    road_ids: tuple[str, ...]
    regime_names: tuple[str, ...]    # by index in est[EST_ACTIVE]; the last is NO_COMPENSATION

    def kernel_arguments(self) -> tuple:
        """ecu_period's arguments after the inputs (engine, wheel, vehicle speed, u0)."""
        return (self.ecfg, self.min_slopes, self.regime_roads, self.tyres, self.weights, self.input_weights,
                self.initial_cov, self.consts, self.cfg, self.horizon_steps, self.workspace, self.out)


class AntiShuffleController:
    def __init__(self, settings: EcuSettings, mode: str, *, backend: str = "auto") -> None:
        if mode not in available_modes(settings):
            raise ValueError(f"unknown controller mode '{mode}' (known: {', '.join(available_modes(settings))})")
        self.settings = settings
        self.mode = mode
        self.backend = resolve_backend(backend)
        p = settings.params
        self._params = p            # the ECU's model of the car; its mass follows ecu.mass if enabled
        self._dt_s = settings.period_s
        self._b = input_matrix(p)
        self._c_cost = output_matrix(p)
        self._envelope = TorqueEnvelope.of(settings.envelope)
        self._friction = FrictionEstimator(p, self._dt_s, settings.friction_filter_time_constant_s)
        self._reference = RigidReference(p, settings.speed_anchor_time_constant_s,
                                         settings.reference_substeps)
        fixed = mode[len(FIXED_PREFIX):] if mode.startswith(FIXED_PREFIX) else None
        self._fixed_regime: Regime | None = settings.regime(fixed) if fixed else None
        self._regimes = {r.name: r for r in settings.regimes}
        self._tyres = {road_id: road.tyre for road_id, road in settings.roads.items()}
        self._road_curves = tuple(self._tyres.values())
        if self.backend == "fast":
            self._init_fast()
        self.reset()

    def _init_fast(self) -> None:
        """Constant parts of the compiled step, computed once: packed parameters, C'QC and
        C'FC per regime, the work arrays; and the kernels compiled (or loaded from the disk
        cache) now, before the first period."""
        kernels.ensure_compiled()
        phys_kernels.ensure_compiled()
        s = self.settings
        c = self._c_cost
        if any(r.input_weight.shape != (1, 1) for r in s.regimes) or self._b.shape != (4, 1):
            raise ValueError("the fast backend handles one input (the engine torque)")
        self._ws = kernels.Workspace()
        self._pack_model()
        self._cfg = np.array([s.envelope.max_abs_nm, s.envelope.max_rate_nm_s, self._dt_s,
                              float(s.reference_substeps), s.speed_anchor_time_constant_s])
        self._tyre_vecs = {road_id: phys_kernels.pack_tyre(tyre) for road_id, tyre in self._tyres.items()}
        self._regime_vecs = {r.name: (kernels.pack_weights(c.T @ r.output_weight @ c, c.T @ r.terminal_weight @ c),
                                      float(r.input_weight[0, 0]))
                             for r in s.regimes}
        self._no_weights = (np.zeros(32), 1.0)
        self._state = np.zeros(kernels.STATE_SIZE)   # reference (w, v) and measurement, filled per step

    def _pack_model(self) -> None:
        s = self.settings
        self._consts = kernels.pack_consts(phys_kernels.pack_params(self._params), self._b[:, 0], _MEASURED,
                                           s.measurement_cov, s.process_cov)

    @property
    def model_mass_kg(self) -> float:
        """The mass of the ECU's model of the car right now (the configured one unless the
        mass estimate is enabled)."""
        return self._params.mass_kg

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
        self._x_prior: np.ndarray | None = None   # set by the first valid step (_initialize)
        self._s_prior: np.ndarray | None = None
        self._input_gain: np.ndarray | None = None   # Bd of the prediction that made x_prior
        self._friction.reset()
        m = s.mass_estimator
        self._mass = MassTracking(initial_mass_state(s.params.mass_kg, m.initial_sigma_rel), s.params.mass_kg)
        self._mass_settling = 0
        self._measured_slip: float | None = None   # the last friction sample's (tangent_model all_roads)

    def export_state(self) -> ControllerState:
        """A snapshot of what this controller has learnt (its arrays copied)."""
        return ControllerState(
            rls=self._rls, switch=self._switch, road_model_id=self._road_model_id,
            compensation_nm=self._compensation_nm, previous_demand_nm=self._previous_demand_nm,
            initialized=self._initialized, friction=self._friction.state, reference=self._reference.state,
            x_prior=None if self._x_prior is None else self._x_prior.copy(),
            s_prior=None if self._s_prior is None else self._s_prior.copy(), mass=self._mass,
            input_gain=None if self._input_gain is None else self._input_gain.copy())

    def with_state(self, state: ControllerState) -> AntiShuffleController:
        """Carry on from ``state`` (of this controller or another one of the same vehicle and
        roads); returns this controller."""
        if state.road_model_id not in self._tyres:
            raise ValueError(f"road model '{state.road_model_id}' is not one of this controller's roads")
        self._rls = state.rls
        self._switch = state.switch
        self._road_model_id = state.road_model_id
        self._compensation_nm = state.compensation_nm
        self._previous_demand_nm = state.previous_demand_nm
        self._initialized = state.initialized
        self._friction.state = state.friction
        self._reference.state = state.reference
        # float64, C-contiguous, our own: the fast backend's kernel updates them in place
        self._x_prior = None if state.x_prior is None else np.array(state.x_prior, dtype=np.float64, order="C")
        self._s_prior = None if state.s_prior is None else np.array(state.s_prior, dtype=np.float64, order="C")
        if state.mass is not None:
            self._mass = state.mass      # the model follows at the next step
        self._input_gain = None if state.input_gain is None else np.array(state.input_gain, dtype=np.float64)
        return self

    def recalibrated(self, settings: EcuSettings) -> AntiShuffleController:
        """A controller like this one (class, mode, backend) built on ``settings``, that
        carries on from this one's state: a calibration write on a running ECU.

        No re-initialization, no jump beyond what the new values ask for, and the output
        envelope still bounds the rate; everything derived from the settings is built afresh,
        so no cache of the old weights survives.  Costs one construction (~0.2 ms with the
        compiled backend).  Tests: ``test_recalibrated_controller_matches_a_fresh_one``
        (nothing stale) and ``test_recalibrating_to_the_same_settings_changes_nothing``."""
        return type(self)(settings, self.mode, backend=self.backend).with_state(self.export_state())

    # -- many periods in one compiled call (the offline closed loop) -------------------------
    @property
    def runs_compiled_periods(self) -> bool:
        """Whether ``compiled_periods`` can run this controller (the fast backend)."""
        return self.backend == "fast"

    def compiled_periods(self) -> CompiledPeriods:
        """This controller's state and constants as the arrays ``ecu._kernels.ecu_period``
        runs on; ``resume`` takes the state back when the caller is done."""
        if not self.runs_compiled_periods:
            raise ValueError("compiled periods need the fast backend")
        s = self.settings
        if self._mass.applied_kg != self._params.mass_kg:   # a mass estimate carried over (with_state)
            self._use_mass(self._mass.applied_kg)
        nan4 = np.full(4, math.nan)
        regime_index = {r.name: k for k, r in enumerate(s.regimes)}
        regime_index[NO_COMPENSATION] = len(s.regimes)
        road_ids = list(self._tyres)
        est = np.zeros(kernels.EST_SIZE)
        friction = self._friction.state
        if friction.previous is not None:
            est[kernels.EST_PREV_ENGINE:kernels.EST_HAS_PREV] = friction.previous
            est[kernels.EST_HAS_PREV] = 1.0
        if friction.filtered is not None:
            est[kernels.EST_SLIP:kernels.EST_HAS_FILTERED] = friction.filtered
            est[kernels.EST_HAS_FILTERED] = 1.0
        est[kernels.EST_RLS_SLOPE], est[kernels.EST_RLS_COV] = self._rls.slope, self._rls.covariance
        if self._measured_slip is not None:
            est[kernels.EST_MEASURED_SLIP], est[kernels.EST_HAS_MEASURED_SLIP] = self._measured_slip, 1.0
        est[kernels.EST_ACTIVE] = regime_index[self._switch.active]
        est[kernels.EST_CANDIDATE] = (kernels.NO_CANDIDATE if self._switch.candidate is None
                                      else regime_index[self._switch.candidate])
        est[kernels.EST_CANDIDATE_FOR_S] = self._switch.candidate_for_s
        est[kernels.EST_ROAD] = road_ids.index(self._road_model_id)
        est[kernels.EST_COMPENSATION] = self._compensation_nm
        est[kernels.EST_PREVIOUS_DEMAND] = self._previous_demand_nm
        est[kernels.EST_INITIALIZED] = float(self._initialized)
        est[kernels.EST_MASS_THETA] = self._mass.state.slope
        est[kernels.EST_MASS_COV] = self._mass.state.covariance
        est[kernels.EST_MASS_APPLIED_KG] = self._mass.applied_kg
        est[kernels.EST_MASS_SETTLING] = self._mass_settling
        ecfg = np.zeros(kernels.ECFG_SIZE)
        ecfg[kernels.ECFG_ALPHA] = self._dt_s / (s.friction_filter_time_constant_s + self._dt_s)
        ecfg[kernels.ECFG_MIN_SLIP], ecfg[kernels.ECFG_MIN_WHEEL] = s.rls.min_slip, s.rls.min_wheel_speed_rad_s
        ecfg[kernels.ECFG_FORGETTING], ecfg[kernels.ECFG_MAX_COV] = s.rls.forgetting, s.rls.max_covariance
        ecfg[kernels.ECFG_SLOPE_LOW], ecfg[kernels.ECFG_SLOPE_HIGH] = s.rls.slope_bounds
        ecfg[kernels.ECFG_INITIAL_SLOPE], ecfg[kernels.ECFG_INITIAL_COV] = s.rls.initial_slope, s.rls.initial_covariance
        ecfg[kernels.ECFG_HYSTERESIS], ecfg[kernels.ECFG_DWELL] = s.switch.hysteresis, s.switch.dwell_s
        ecfg[kernels.ECFG_ALL_ROADS] = float(s.switch.tangent_model == "all_roads")
        ecfg[kernels.ECFG_FIXED] = -1.0 if self._fixed_regime is None else regime_index[self._fixed_regime.name]
        ecfg[kernels.ECFG_CONTROLS] = float(self.mode != MODE_NONE)
        ecfg[kernels.ECFG_RAMP_OUT_RATE] = self._envelope.ramp_out_rate_nm_s
        m = s.mass_estimator
        nominal_kg = s.params.mass_kg
        low, high = m.bounds_rel
        ecfg[kernels.ECFG_MASS_ENABLED], ecfg[kernels.ECFG_MASS_FORGETTING] = float(m.enabled), m.forgetting
        ecfg[kernels.ECFG_MASS_MAX_COV] = max_covariance(nominal_kg, m.max_sigma_rel)
        ecfg[kernels.ECFG_MASS_MIN_SPEED] = m.min_speed_m_s
        ecfg[kernels.ECFG_MASS_LOW_KG], ecfg[kernels.ECFG_MASS_HIGH_KG] = low * nominal_kg, high * nominal_kg
        ecfg[kernels.ECFG_MASS_STEP_REL] = m.step_rel
        ecfg[kernels.ECFG_MASS_SETTLING_PERIODS] = 1 + math.ceil(3.0 * s.friction_filter_time_constant_s / self._dt_s)
        weights = np.zeros((len(s.regimes) + 1, 32))
        input_weights = np.ones(len(s.regimes) + 1)
        for k, regime in enumerate(s.regimes):
            weights[k], input_weights[k] = self._regime_vecs[regime.name]
        state = np.zeros(kernels.STATE_SIZE)
        state[:2] = (math.nan, math.nan) if self._reference.state is None else self._reference.state
        return CompiledPeriods(
            est=est, state=state,
            x_prior=nan4.copy() if self._x_prior is None else self._x_prior.copy(),
            s_prior=np.full((4, 4), math.nan) if self._s_prior is None else self._s_prior.copy(),
            ecfg=ecfg, min_slopes=np.array([r.min_slope for r in s.regimes]),
            regime_roads=np.array([road_ids.index(r.road_model) for r in s.regimes], dtype=np.int64),
            tyres=np.array([self._tyre_vecs[road_id] for road_id in road_ids]), weights=weights,
            input_weights=input_weights, initial_cov=np.array(s.initial_cov, dtype=np.float64, order="C"),
            consts=self._consts.copy(), cfg=self._cfg, horizon_steps=s.horizon_steps, workspace=self._ws.buf,
            out=self._ws.out, road_ids=tuple(road_ids), regime_names=tuple(regime_index))

    def resume(self, periods: CompiledPeriods) -> None:
        """Carry on from the state ``periods`` left (after ``compiled_periods`` and kernel calls)."""
        est = periods.est
        names = periods.regime_names
        candidate = int(est[kernels.EST_CANDIDATE])
        reference = None if math.isnan(periods.state[0]) else RigidState._make(periods.state[:2].tolist())
        initialized = bool(est[kernels.EST_INITIALIZED])
        self.with_state(ControllerState(
            rls=RlsState(slope=float(est[kernels.EST_RLS_SLOPE]), covariance=float(est[kernels.EST_RLS_COV])),
            switch=SwitchState(active=names[int(est[kernels.EST_ACTIVE])],
                               candidate=None if candidate == kernels.NO_CANDIDATE else names[candidate],
                               candidate_for_s=float(est[kernels.EST_CANDIDATE_FOR_S])),
            road_model_id=periods.road_ids[int(est[kernels.EST_ROAD])],
            compensation_nm=float(est[kernels.EST_COMPENSATION]),
            previous_demand_nm=float(est[kernels.EST_PREVIOUS_DEMAND]),
            initialized=initialized,
            friction=FrictionState(
                tuple(est[kernels.EST_PREV_ENGINE:kernels.EST_HAS_PREV].tolist()) if est[kernels.EST_HAS_PREV] else None,
                tuple(est[kernels.EST_SLIP:kernels.EST_HAS_FILTERED].tolist()) if est[kernels.EST_HAS_FILTERED] else None),
            reference=reference,
            x_prior=None if reference is None else periods.x_prior,
            s_prior=None if reference is None else periods.s_prior,
            mass=MassTracking(RlsState(slope=float(est[kernels.EST_MASS_THETA]),
                                       covariance=float(est[kernels.EST_MASS_COV])),
                              float(est[kernels.EST_MASS_APPLIED_KG])),
            input_gain=self._ws.bd.copy() if initialized else None))
        if est[kernels.EST_HAS_MEASURED_SLIP]:
            self._measured_slip = float(est[kernels.EST_MEASURED_SLIP])
        self._mass_settling = int(est[kernels.EST_MASS_SETTLING])
        if self._mass.applied_kg != self._params.mass_kg:
            self._use_mass(self._mass.applied_kg)

    def _regime_road(self, name: str) -> str:
        if name == NO_COMPENSATION:
            return self.settings.regimes[-1].road_model
        return self._regimes[name].road_model

    def _initialize(self, inputs: EcuInputs, road: MagicFormula) -> None:
        self._reference.reset(inputs.wheel_speed_rad_s, inputs.vehicle_speed_m_s)
        x0 = self._reference.operating_point(inputs.demand_torque_nm, road)
        # float64, C-contiguous: the fast backend's kernel updates these two in place
        self._x_prior = np.array([inputs.engine_speed_rad_s, inputs.wheel_speed_rad_s,
                                  x0.shaft_twist_rad, inputs.vehicle_speed_m_s], dtype=np.float64)
        self._s_prior = np.array(self.settings.initial_cov, dtype=np.float64, order="C")
        self._input_gain = None   # this prior comes from measurements, not from a prediction
        self._previous_demand_nm = inputs.demand_torque_nm
        self._friction.reset()
        # the friction filter starts from one noisy sample: let it settle (3 time constants)
        # before its acceleration counts for the mass
        self._mass_settling = 1 + math.ceil(3.0 * self.settings.friction_filter_time_constant_s / self._dt_s)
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
        applied_nm, measured = self._applied_compensation(inputs)
        road, regime_name, slope_estimate, model_slope = self._estimate_and_switch(inputs, applied_nm)
        controlling = self.mode != MODE_NONE and regime_name != NO_COMPENSATION
        if self.backend == "fast":
            x_hat, x0 = self._numerics_fast(inputs, road, regime_name, model_slope, controlling)
        else:
            x_hat, x0 = self._numerics_reference(inputs, road, regime_name, model_slope, controlling)
        self._previous_demand_nm = inputs.demand_torque_nm
        return EcuOutput(
            compensation_nm=self._compensation_nm,
            active=controlling,
            regime=regime_name,
            slope_estimate=slope_estimate,
            secant_estimate=self._rls.slope,
            estimated_state=x_hat,
            operating_state=x0,
            numeric_fault=False,
            applied_compensation_nm=applied_nm,
            torque_measured=measured,
        )

    def _applied_compensation(self, inputs: EcuInputs) -> tuple[float, bool]:
        """The compensation that acted over the last period, and whether it was measured:
        the engine's report when there is one, else the own command (which the engine may not
        have applied: listen-only, its demand-only fallback, a late or lost answer).  The
        prediction made with the own command is corrected to it here (the model is linear in
        the input: x_prior += Bd (applied - commanded))."""
        measured = inputs.applied_compensation_nm
        if measured is None or not math.isfinite(measured):
            return self._compensation_nm, False
        if self._initialized and self._input_gain is not None:
            self._x_prior += self._input_gain * (measured - self._compensation_nm)
        return measured, True

    def _estimate_and_switch(self, inputs: EcuInputs, applied_compensation_nm: float
                             ) -> tuple[MagicFormula, str, float, float]:
        """Road estimate and switch, the same for both backends: returns the road model in
        force, the regime, the tangent slope estimate and the slope the model A uses."""
        s = self.settings
        p = self._params
        road = self._tyres[self._road_model_id]
        if self._mass.applied_kg != p.mass_kg:   # a mass estimate carried over (with_state)
            self._use_mass(self._mass.applied_kg)
            p = self._params
        if not self._initialized:
            self._initialize(inputs, road)

        # Road estimate: tyre force over the last period -> RLS on the secant (eq. 17-19).
        applied_nm = self._previous_demand_nm + applied_compensation_nm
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
            if not low <= updated.slope <= high:
                # No tyre has that slope: a wrong measurement, not a road.  Start the road
                # estimate afresh and treat the cycle as a numeric fault (safe ramp).
                self._rls = RlsState(slope=s.rls.initial_slope, covariance=s.rls.initial_covariance)
                raise ValueError(f"slope estimate {updated.slope:.3g} outside {s.rls.slope_bounds}")
            self._rls = updated
        if sample is not None and s.mass_estimator.enabled:
            if self._mass_settling > 0:
                self._mass_settling -= 1
            elif inputs.vehicle_speed_m_s > s.mass_estimator.min_speed_m_s:
                self._estimate_mass(sample)

        operating_slip = slip_ratio(*self._reference.state, p.wheel_radius_m)
        if s.switch.tangent_model == "all_roads":
            if sample is not None:
                self._measured_slip = sample.slip
            slip = self._measured_slip if self._measured_slip is not None else operating_slip
            slope_estimate = tangent_from_secant_all_roads(self._rls.slope, self._road_curves, slip)
        else:
            slope_estimate = tangent_from_secant(self._rls.slope, road, operating_slip)

        # Adaptive switch (Table I); a fixed controller keeps its regime and road model.
        # In mode "none" the switch still runs: telemetry shows what the ECU would choose.
        if self._fixed_regime is None:
            self._switch = next_regime(self._switch, slope_estimate, self._dt_s, s.regimes,
                                       s.switch.hysteresis, s.switch.dwell_s)
            if self._switch.active != NO_COMPENSATION:
                new_road_id = self._regime_road(self._switch.active)
                if new_road_id != self._road_model_id:
                    self._reference.rebase_road(road, self._tyres[new_road_id])
                    self._road_model_id = new_road_id
                    road = self._tyres[new_road_id]
        regime_name = self._switch.active
        model_slope = (road.slope(operating_slip) if self._fixed_regime is not None
                       else slope_estimate)
        return road, regime_name, slope_estimate, model_slope

    def _estimate_mass(self, sample) -> None:
        """Mass RLS (ecu/mass.py); the model follows once the estimate has moved by step_rel."""
        m = self.settings.mass_estimator
        nominal = self.settings.params.mass_kg
        state = mass_update(self._mass.state, sample, self._params, m.forgetting,
                            max_covariance(nominal, m.max_sigma_rel))
        low, high = m.bounds_rel
        estimate = min(max(mass_estimate_kg(state), low * nominal), high * nominal)
        applied = self._mass.applied_kg
        if abs(estimate - applied) > m.step_rel * applied:
            applied = estimate
        self._mass = MassTracking(state, applied)
        if applied != self._params.mass_kg:
            self._use_mass(applied)

    def _use_mass(self, mass_kg: float) -> None:
        """Rebuild the model of the car around a new mass: Fz of the friction estimate, the
        rigid reference, the Jacobian and the Kalman model (packed anew for the fast backend)."""
        self._params = dataclasses.replace(self.settings.params, mass_kg=mass_kg)
        self._friction.use_params(self._params)
        self._reference.use_params(self._params)
        if self.backend == "fast":
            self._pack_model()

    def _numerics_reference(self, inputs: EcuInputs, road: MagicFormula, regime_name: str,
                            model_slope: float, controlling: bool) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Operating point to next prior with the readable numpy/scipy functions."""
        s = self.settings
        p = self._params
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
        requested = 0.0
        if controlling:
            feedback = self._feedback_gain(ad, bd, self._regimes[regime_name])
            requested = float(-(feedback @ (x_hat - x0))[0])
        if not math.isfinite(requested) or not np.all(np.isfinite(x_hat)):
            raise ValueError("non-finite estimate or command")
        self._compensation_nm = self._envelope.limit(requested, self._compensation_nm, self._dt_s)

        # Prediction to the next period, with the operating point's drift Gamma f(x0, u0).
        drift = np.asarray(derivative(x0_state, u0, road, p))
        self._x_prior, self._s_prior = time_update(
            x_hat, s_post, x0, ad, bd, gamma, drift, np.array([self._compensation_nm]), s.process_cov)
        self._input_gain = bd[:, 0].copy()
        self._reference.advance(u0, road, self._dt_s, float(x_hat[3]))
        return tuple(float(v) for v in x_hat), tuple(float(v) for v in x0)

    def _feedback_gain(self, ad: np.ndarray, bd: np.ndarray, regime: Regime) -> np.ndarray:
        """L_FB_0 of the N-step problem (reference backend; a subclass may swap the solver)."""
        return first_move(ad, bd, self._c_cost, regime.output_weight, regime.input_weight,
                          regime.terminal_weight, self.settings.horizon_steps).feedback

    def _numerics_fast(self, inputs: EcuInputs, road: MagicFormula, regime_name: str,
                       model_slope: float, controlling: bool) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The same as _numerics_reference in one call of the compiled kernel."""
        state = self._state
        state[0], state[1] = self._reference.state
        state[2] = inputs.engine_speed_rad_s
        state[3] = inputs.wheel_speed_rad_s
        state[4] = inputs.vehicle_speed_m_s
        weights, r = self._regime_vecs[regime_name] if controlling else self._no_weights
        ws = self._ws
        status = kernels.control_numerics(
            state, self._x_prior, self._s_prior, inputs.demand_torque_nm, model_slope,
            self._tyre_vecs[self._road_model_id],
            self._consts, self._cfg, controlling, weights, r, self.settings.horizon_steps, self._compensation_nm,
            ws.buf, ws.out)
        if status != kernels.OK:
            raise ValueError("non-finite estimate or command" if status == kernels.NON_FINITE
                             else "innovation covariance not positive definite")
        out = ws.out.tolist()
        self._compensation_nm = out[kernels.OUT_COMPENSATION]
        if self._input_gain is None:
            self._input_gain = np.empty(ws.bd.size)
        np.copyto(self._input_gain, ws.bd)   # the kernel's Bd of this prediction
        self._reference.state = RigidState._make(state[:2].tolist())
        return tuple(out[0:4]), tuple(out[4:8])

    def _safe_output(self, numeric_fault: bool) -> EcuOutput:
        self._compensation_nm = self._envelope.limit(0.0, self._compensation_nm, self._dt_s, ramping_out=True)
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
    isfinite = math.isfinite
    return (isfinite(inputs.engine_speed_rad_s) and isfinite(inputs.wheel_speed_rad_s)
            and isfinite(inputs.vehicle_speed_m_s) and isfinite(inputs.demand_torque_nm))
