"""The ECU's A2L description: every calibration parameter as a CHARACTERISTIC, every
telemetry signal of ``ecu/xcp_layout.py`` as a MEASUREMENT, the XCP slave on its transports.

Built from the same parameter table and layout the running ECU serves, so a tool that loads
the file reads and writes the addresses the ECU answers on.  The characteristic limits are
the parameters' calibration limits (what may change while the car drives); a weight's limit
bounds each entry's magnitude.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from antishuffle import __version__
from antishuffle.xcp.a2l import (
    A2lModule,
    Characteristic,
    CompuMethod,
    Group,
    Measurement,
    MemorySegment,
    XcpDescription,
    XcpEvent,
)
from antishuffle.xcp.slave import OPTIONAL_COMMANDS
from ecu.calibration.parameter_set import CalibrationSet
from ecu.calibration.table import BOUNDS, WEIGHT
from ecu.xcp_binding import EVENTS, MAX_DAQ_LISTS
from ecu.xcp_layout import (
    CALIBRATION_BASE,
    MEASUREMENT_BASE,
    UPPER_TRIANGLE,
    calibration_layout,
    measurement_layout,
)

DEFAULT_CAN_BAUDRATE = 500_000
_TYPE_RANGE = {"FLOAT32_IEEE": (-3.4e38, 3.4e38), "ULONG": (0, 0xFFFFFFFF), "UBYTE": (0, 255)}


def _unit_compu(unit: str, cache: dict[str, CompuMethod]) -> CompuMethod:
    if unit not in cache:
        slug = re.sub(r"[^A-Za-z0-9]+", "_", unit).strip("_") or "none"
        cache[unit] = CompuMethod(f"CM.{slug}", f"identity, {unit}", unit)
    return cache[unit]


def ecu_a2l(calibration: CalibrationSet, *, udp: tuple[str, int] | None,
            can: tuple[int, int] | None, can_baudrate: int = DEFAULT_CAN_BAUDRATE) -> A2lModule:
    """The A2L module of the ECU running ``calibration``; ``udp`` = (address, port) and
    ``can`` = (command id, response id) of the transports to describe."""
    units: dict[str, CompuMethod] = {}
    cells = calibration_layout(calibration.parameters)
    characteristics = []
    for cell in cells:
        p = cell.parameter
        if p.kind == WEIGHT:
            order = " ".join(f"m{i}{j}" for i, j in UPPER_TRIANGLE)
            text = f"{p.key}: {p.description}; upper triangle {order}"
            lower, upper = -p.high, p.high
        elif p.kind == BOUNDS:
            text, lower, upper = f"{p.key}: {p.description}; [low, high]", p.low, p.high
        else:
            text, lower, upper = f"{p.key}: {p.description}", p.low, p.high
        characteristics.append(Characteristic(cell.name, text, cell.address, cell.a2l_type,
                                              _unit_compu(p.unit, units), lower, upper, cell.count))
    regimes = [r.name for r in calibration.settings.regimes]
    signals = measurement_layout(regimes)
    enumerations: dict[tuple[tuple[int, str], ...], CompuMethod] = {}
    measurements = []
    for signal in signals:
        if signal.choices:
            compu = enumerations.setdefault(signal.choices, CompuMethod(
                f"CM.{signal.field}", f"enumeration of {signal.field}", "", signal.choices))
        else:
            compu = _unit_compu(signal.unit, units)
        lower, upper = _TYPE_RANGE[signal.a2l_type]
        if signal.choices:
            upper = max(raw for raw, _ in signal.choices)
        measurements.append(Measurement(signal.name, f"{signal.field}: {signal.description}", signal.address,
                                        signal.a2l_type, compu, lower, upper))
    cal_end = max(c.address + c.size for c in cells)
    meas_end = max(s.address + s.size for s in signals)
    segments = (MemorySegment("calibration", "calibration parameters (the values the next cycle runs on)", "DATA",
                              CALIBRATION_BASE, cal_end - CALIBRATION_BASE),
                MemorySegment("measurements", "telemetry signals of the last 20 ms cycle (read-only)", "VARIABLES",
                              MEASUREMENT_BASE, meas_end - MEASUREMENT_BASE))
    groups = [Group("calibration", "every calibration parameter", tuple(c.name for c in characteristics)),
              Group("telemetry", "the ECU's signals, every 20 ms", measurements=tuple(m.name for m in measurements))]
    for name in regimes:
        members = tuple(c.name for c in cells if c.key.startswith(f"regimes/{name}/"))
        groups.append(Group(f"regime.{name}", f"Table I weight set {name}", members))
    xcp = XcpDescription(
        events=tuple(XcpEvent(e.name, f"cyc{e.cycle_ms}ms"[:8], index, e.cycle_ms) for index, e in enumerate(EVENTS)),
        optional_commands=tuple(c.name for c in OPTIONAL_COMMANDS), max_daq=MAX_DAQ_LISTS,
        can=(can[0], can[1], can_baudrate) if can is not None else None, udp=udp)
    return A2lModule(project="antishuffle", module="ASC", version=__version__,
                     description="antishuffle anti-shuffle controller ECU (Hao et al., ACC 2019)",
                     characteristics=characteristics, measurements=measurements, segments=segments, xcp=xcp,
                     groups=groups)


def characteristic_keys(names: Sequence[str], calibration: CalibrationSet) -> dict[str, str]:
    """A2L characteristic name -> calibration key, for the parameters of ``calibration``."""
    by_name = {cell.name: cell.key for cell in calibration_layout(calibration.parameters)}
    return {name: by_name[name] for name in names if name in by_name}


__all__ = ["DEFAULT_CAN_BAUDRATE", "characteristic_keys", "ecu_a2l"]
