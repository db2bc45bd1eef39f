"""Python mirrors of the DBC's enumerations and of the ASC_Status fault bit field.

The DBC is the contract; these classes exist so that services write
``AscMode.ACTIVE`` instead of ``1``. ``tests/bus/test_dbc_contract.py`` checks that each
one matches the DBC value table (or, for ``FaultFlag``, the FaultFlags comment) name
for name and value for value.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from types import MappingProxyType


class AscMode(enum.IntEnum):
    """``ASC_TorqueComp.Mode``: operating mode of the anti-shuffle controller."""

    OFF = 0
    """Disabled by configuration; TorqueComp is 0 and Active is 0."""
    ACTIVE = 1
    """Controlling: the EMS applies TorqueComp (Active = 1)."""
    RAMP_OUT = 2
    """Leaving ACTIVE: TorqueComp fades to 0 (Active = 1 until it is 0)."""
    PASSIVE = 3
    """Listen-only: estimating, TorqueComp is not applied (Active = 0)."""
    SAFE = 4
    """A fault is latched: TorqueComp is 0 and Active is 0."""


class RoadClass(enum.IntEnum):
    """``ASC_Status.RoadClass``: the road whose weight set is active (paper Table I)."""

    UNKNOWN = 0
    DRY_ASPHALT = 1
    WET_ASPHALT = 2
    COBBLE = 3
    NONE_LOW_MU = 4
    """Slope below the cobble band (e.g. ice): no compensation."""


class FaultFlag(enum.IntFlag):
    """``ASC_Status.FaultFlags``: bit set = the fault was present at least once since
    the previous ASC_Status frame. Bit 15 is reserved and sent as 0."""

    EMS_ENGINE_DATA_TIMEOUT = 1 << 0
    ESC_WHEEL_SPEED_FRONT_TIMEOUT = 1 << 1
    ESC_WHEEL_SPEED_REAR_TIMEOUT = 1 << 2
    COUNTER_ERROR = 1 << 3
    CRC_ERROR = 1 << 4
    DLC_ERROR = 1 << 5
    OUT_OF_RANGE = 1 << 6
    DECODE_ERROR = 1 << 7
    NUMERIC_FAULT = 1 << 8
    OVERRUN = 1 << 9
    TX_ERROR = 1 << 10
    IMPLAUSIBLE_INPUT = 1 << 11
    STUCK_INPUT = 1 << 12
    BUS_BABBLE = 1 << 13
    FOREIGN_SENDER = 1 << 14


#: Input faults that make a cycle's inputs unusable at once (the compensation ramps out and
#: the recovery time starts), besides the timeouts.
INPUT_REJECTING_FAULTS = (FaultFlag.COUNTER_ERROR | FaultFlag.CRC_ERROR | FaultFlag.DLC_ERROR
                          | FaultFlag.OUT_OF_RANGE | FaultFlag.DECODE_ERROR | FaultFlag.IMPLAUSIBLE_INPUT
                          | FaultFlag.STUCK_INPUT | FaultFlag.BUS_BABBLE | FaultFlag.FOREIGN_SENDER)

#: The timeout bit of each input message of the ASC.
TIMEOUT_FAULT_BY_MESSAGE: Mapping[str, FaultFlag] = MappingProxyType({
    "EMS_EngineData": FaultFlag.EMS_ENGINE_DATA_TIMEOUT,
    "ESC_WheelSpeedFront": FaultFlag.ESC_WHEEL_SPEED_FRONT_TIMEOUT,
    "ESC_WheelSpeedRear": FaultFlag.ESC_WHEEL_SPEED_REAR_TIMEOUT,
})
