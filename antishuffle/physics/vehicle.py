"""Vehicle and driveline parameters (paper Table II plus docs/plant-spec.md)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Parameters of the 3-DOF model.  Units are SI; torques per engine or per wheel as named.

    Two half-shafts drive two wheels; ``wheel_inertia_kg_m2`` is one wheel (paper eq. 1).
    """

    mass_kg: float = 1420.0
    drag_coefficient: float = 0.12
    frontal_area_m2: float = 2.2
    air_density_kg_m3: float = 1.225
    rolling_coeff: float = 0.057            # cr1 [m/s^2]: printed as M*cr1 in eq. 1
    rolling_coeff_per_speed: float = 0.052  # cr2 [1/s]: printed as M*cr2*x4 in eq. 1
    engine_inertia_kg_m2: float = 0.2       # J1
    wheel_inertia_kg_m2: float = 1.53       # J2, one driven wheel
    shaft_stiffness_nm_rad: float = 4650.0  # kr, one half-shaft, wheel side
    shaft_damping_nm_s_rad: float = 4.76    # cr, one half-shaft, wheel side
    gear_ratio: float = 13.75               # i, gearbox times final drive
    wheel_radius_m: float = 0.30            # r (plant-spec)
    engine_friction_nm_s_rad: float = 0.01  # b1 (plant-spec)
    wheel_friction_nm_s_rad: float = 0.10   # b2, per wheel (plant-spec)
    gravity_m_s2: float = 9.81

    @property
    def normal_load_n(self) -> float:
        """Fz = M g / 4: static load on one driven wheel (paper, no pitch or load transfer)."""
        return self.mass_kg * self.gravity_m_s2 / 4.0

    @property
    def rigid_wheel_inertia_kg_m2(self) -> float:
        """Inertia seen by one driven wheel when the shafts are rigid: J2 + J1 i^2 / 2."""
        return self.wheel_inertia_kg_m2 + 0.5 * self.engine_inertia_kg_m2 * self.gear_ratio**2
