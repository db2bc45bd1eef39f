"""Pure physics of the 3-DOF driveline + tyre + vehicle model (Hao et al. 2019, eq. 1)."""

from antishuffle.physics.tyre import MagicFormula
from antishuffle.physics.vehicle import VehicleParams

__all__ = ["MagicFormula", "VehicleParams"]
