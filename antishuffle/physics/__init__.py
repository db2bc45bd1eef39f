"""Pure physics of the 3-DOF driveline + tyre + vehicle model (Hao et al. 2019, eq. 1).

    vehicle.py    ``VehicleParams``: Table II plus the values of docs/plant-spec.md
    tyre.py       ``MagicFormula``: the friction curve of a road and its slope
    driveline.py  eq. 1, its rigid-driveline twin, quasi-static states, one RK4 step
    _kernels.py   the same arithmetic compiled with numba, and the plant loop over many steps
"""

from antishuffle.physics.tyre import MagicFormula
from antishuffle.physics.vehicle import VehicleParams

__all__ = ["MagicFormula", "VehicleParams"]
