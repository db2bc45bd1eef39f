"""antishuffle: shared code of the anti-shuffle ECU and the plant simulator.

Where things live:
    antishuffle/physics   the driveline + tyre + vehicle equations (paper eq. 1), pure
    antishuffle/          configuration loading, metrics, plots, offline closed loop, CLI
    ecu/                  the ECU's numerics (estimation, control) and, later, its service loop
    plant_sim/            the plant simulator: integration, scenarios, sensors, reference
"""

__version__ = "0.1.0"
