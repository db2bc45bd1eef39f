"""What both nodes read the DBC the same way for: message names, units, road classes, period.

The DBC fixes layouts, scaling, ranges and cycle times; this module names the parts of it
that the ECU and the plant both use, so that neither side learns them from the other:

    the nodes            ``ECU_NODE`` (ASC) and the plant's two nodes (EMS, ESC)
    the messages         the plant's three sensor frames (the ECU's inputs; the front
                         wheels' frame is the ECU's trigger), the ECU's two frames
    the engine speed     rpm on the bus, rad/s on both sides (``RAD_S_PER_RPM``)
    the road classes     ``ASC_Status.RoadClass`` <-> the name of the Table I weight set
                         that stands for it (``ROAD_CLASS_BY_REGIME``, ``REGIME_BY_ROAD_CLASS``)
    the period           the cycle time of the trigger frame (``control_period_s``)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

from cantools.database.can import Database

from antishuffle.bus.enums import RoadClass

ECU_NODE = "ASC"
ENGINE_NODE = "EMS"
ESC_NODE = "ESC"

ENGINE_MESSAGE = "EMS_EngineData"
FRONT_WHEELS_MESSAGE = "ESC_WheelSpeedFront"   # the driven wheels; the ECU's 50 Hz trigger
REAR_WHEELS_MESSAGE = "ESC_WheelSpeedRear"
TRIGGER_MESSAGE = FRONT_WHEELS_MESSAGE
SENSOR_MESSAGES = (ENGINE_MESSAGE, FRONT_WHEELS_MESSAGE, REAR_WHEELS_MESSAGE)
"""The plant's frames of every cycle: the ECU's inputs."""
COMPENSATION_MESSAGE = "ASC_TorqueComp"
STATUS_MESSAGE = "ASC_Status"

# Both directions written out (not one as 1/the other): the two sides have always computed
# them this way, and the golden log replays to the last bit.
RAD_S_PER_RPM = 2.0 * math.pi / 60.0
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

NO_REGIME = "none"
"""The weight-set name of ``RoadClass.NONE_LOW_MU``: no compensation (below Table I)."""

ROAD_CLASS_BY_REGIME: Mapping[str, RoadClass] = MappingProxyType({
    "dry": RoadClass.DRY_ASPHALT, "wet": RoadClass.WET_ASPHALT, "cobble": RoadClass.COBBLE,
    NO_REGIME: RoadClass.NONE_LOW_MU})
"""The weight set (Table I row) each road class stands for; a weight set named otherwise
is sent as ``RoadClass.UNKNOWN``."""
REGIME_BY_ROAD_CLASS: Mapping[int, str] = MappingProxyType({int(v): k for k, v in ROAD_CLASS_BY_REGIME.items()})
REGIME_NAMES: tuple[str, ...] = (NO_REGIME, *(k for k in ROAD_CLASS_BY_REGIME if k != NO_REGIME))
"""Every weight-set name ``ASC_Status.RoadClass`` can carry, ``NO_REGIME`` first."""


def regime_of_road_class(road_class: int) -> str:
    """The weight-set name ``ASC_Status.RoadClass`` reports; ``NO_REGIME`` for ``UNKNOWN``."""
    return REGIME_BY_ROAD_CLASS.get(int(road_class), NO_REGIME)


def cycle_time_s(database: Database, message_name: str) -> float:
    """The DBC cycle time of ``message_name``, in s; ``ValueError`` when it has none."""
    cycle_ms = database.get_message_by_name(message_name).cycle_time
    if not cycle_ms:
        raise ValueError(f"{message_name} has no cycle time in the DBC")
    return cycle_ms / 1000.0


def control_period_s(database: Database) -> float:
    """The period both nodes run on: the cycle time of the trigger frame, which every sensor
    frame shares (``ValueError`` otherwise: the plant sends them together)."""
    periods = {name: cycle_time_s(database, name) for name in SENSOR_MESSAGES}
    if len(set(periods.values())) != 1:
        raise ValueError(f"the sensor frames must share one cycle time in the DBC, got {periods}")
    return periods[TRIGGER_MESSAGE]
