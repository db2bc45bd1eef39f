"""The moving operating point (x0, u0): a rigid-driveline reference model inside the ECU.

There is no x' = 0 equilibrium while the car accelerates, so the linearization point of
eq. 3 moves with a rigid-driveline model (eq. 1 with kr -> infinity, x1 = i x2) driven by the
driver's demand torque u0.  It keeps the tyre-slip dynamics (docs/paper-notes.md: a quasi-static
slip makes the wheel-speed reference jump at each tip-in).  Its vehicle speed is pulled
toward the measured one with a slow time constant so that model errors (mass, grade, road
model) cannot make the reference drift away from the car; the time constant is far slower
than the 1-10 Hz shuffle, which therefore stays in the deviation the controller damps.

The slip pole is stiff (-95 to -800 rad/s), so the 20 ms step is integrated with a few
linearly implicit (Rosenbrock-Euler) sub-steps, which are stable for any step size.
"""

from __future__ import annotations

import math

from antishuffle.physics import MagicFormula, VehicleParams
from antishuffle.physics.driveline import (
    DrivelineState,
    RigidState,
    flexible_from_rigid,
    rigid_derivative,
    slip_ratio,
)


class RigidReference:
    def __init__(self, params: VehicleParams, speed_anchor_time_constant_s: float,
                 substeps: int = 2) -> None:
        self._p = params
        self._anchor_tau_s = speed_anchor_time_constant_s
        self._substeps = substeps
        self.state: RigidState | None = None

    def use_params(self, params: VehicleParams) -> None:
        """Continue with another model of the car (a new mass estimate); the state is kept."""
        self._p = params

    def reset(self, wheel_speed_rad_s: float, vehicle_speed_m_s: float) -> None:
        self.state = RigidState(wheel_speed_rad_s, vehicle_speed_m_s)

    def rebase_road(self, old_road: MagicFormula, new_road: MagicFormula) -> None:
        """Re-initialize on a change of road model (cf. eq. 13): keep the vehicle speed and the
        traction force, and move the wheel speed to the slip the new model needs for it.
        Without this the reference wheel speed would jump through its slip dynamics and the
        controller would answer the jump with a torque spike."""
        w, v = self.state
        r = self._p.wheel_radius_m
        mu = old_road.friction(slip_ratio(w, v, r))
        peak = new_road.friction(new_road.peak_slip())
        # The magic formula is odd in s: a braking force maps to the mirrored slip.
        slip = math.copysign(new_road.slip_at_friction(min(abs(mu), peak)), mu)
        self.state = RigidState(v / (r * (1.0 - slip)), v)

    def operating_point(self, demand_torque_nm: float, road: MagicFormula) -> DrivelineState:
        """x0 of the flexible model that moves like the rigid reference under u0 right now."""
        return flexible_from_rigid(self.state, demand_torque_nm, road, self._p)

    def advance(self, demand_torque_nm: float, road: MagicFormula, dt_s: float,
                measured_vehicle_speed_m_s: float) -> None:
        """Integrate over one ECU period with u0 held, then anchor the vehicle speed."""
        h = dt_s / self._substeps
        w, v = self.state
        for _ in range(self._substeps):
            dw, dv = rigid_derivative(RigidState(w, v), demand_torque_nm, road, self._p)
            jac = self._jacobian(w, v, demand_torque_nm, road, (dw, dv))
            # (I - h J) delta = h f
            a11, a12 = 1.0 - h * jac[0][0], -h * jac[0][1]
            a21, a22 = -h * jac[1][0], 1.0 - h * jac[1][1]
            det = a11 * a22 - a12 * a21
            w += h * (a22 * dw - a12 * dv) / det
            v += h * (a11 * dv - a21 * dw) / det
        if self._anchor_tau_s > 0.0 and math.isfinite(measured_vehicle_speed_m_s):
            v += (measured_vehicle_speed_m_s - v) * (dt_s / (self._anchor_tau_s + dt_s))
        self.state = RigidState(w, v)

    def _jacobian(self, w: float, v: float, torque_nm: float, road: MagicFormula,
                  f0: tuple[float, float]) -> tuple[tuple[float, float], tuple[float, float]]:
        """Forward-difference Jacobian of the 2-state rigid model (cheap, and only the implicit
        step's stability depends on it, not its accuracy)."""
        eps_w = 1e-6 * max(1.0, abs(w))
        eps_v = 1e-6 * max(1.0, abs(v))
        fw = rigid_derivative(RigidState(w + eps_w, v), torque_nm, road, self._p)
        fv = rigid_derivative(RigidState(w, v + eps_v), torque_nm, road, self._p)
        return (((fw[0] - f0[0]) / eps_w, (fv[0] - f0[0]) / eps_v),
                ((fw[1] - f0[1]) / eps_w, (fv[1] - f0[1]) / eps_v))
