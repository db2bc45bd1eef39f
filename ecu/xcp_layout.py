"""Where the ECU's calibration parameters and telemetry signals sit in XCP memory, and how
their values look as bytes.  Pure: the A2L writer and the XCP binding both build on it, so
the file a tool loads and the ECU it talks to agree by construction.

Calibration parameters (``ecu.calibration.parameter_table``, in table order) from
``CALIBRATION_BASE``, each 8-byte aligned, Intel byte order:

    number     FLOAT64_IEEE                 (R, min_slope, hysteresis, sigmas, limits, ...)
    integer    ULONG                        (controller/horizon_steps)
    bounds     2 x FLOAT64_IEEE [low, high] (rls/slope_bounds)
    weight3    6 x FLOAT64_IEEE, the upper triangle of the symmetric 3x3 matrix, row by row:
               m00 m01 m02 m11 m12 m22 (F, Q); one number per independent entry, so a matrix
               written entry by entry stays symmetric at every step

Telemetry signals (the numeric, boolean and enumerated fields of ``ecu/telemetry``, schema
order, plus the cycle counter and time) from ``MEASUREMENT_BASE``, read-only, 4 bytes each
(FLOAT32_IEEE, ULONG) or 1 (UBYTE for booleans and enumerations): four bytes is what one
classic CAN DAQ packet can carry next to its identifier.  A nullable value that is
unavailable reads as NaN.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from antishuffle.bus import AscMode
from antishuffle.telemetry.schema import BOOLEAN, ECU_TELEMETRY, INTEGER, NUMBER, STRING
from ecu.calibration.table import BOUNDS, WEIGHT, Parameter
from ecu.calibration.table import INTEGER as PARAM_INTEGER
from ecu.calibration.table import NUMBER as PARAM_NUMBER
from ecu.regimes import NO_COMPENSATION

CALIBRATION_BASE = 0x0001_0000
MEASUREMENT_BASE = 0x0002_0000
ADDRESS_EXTENSION = 0
EVENT_CYCLE = 0      # the XCP event channel of the 20 ms cycle
UPPER_TRIANGLE = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))

_FORMATS = {"f8": "<d", "f4": "<f", "u4": "<I", "u1": "<B"}
_A2L_TYPES = {"f8": "FLOAT64_IEEE", "f4": "FLOAT32_IEEE", "u4": "ULONG", "u1": "UBYTE"}
_NAME_CHARS = re.compile(r"[^A-Za-z0-9_]")


def a2l_name(key: str) -> str:
    """The A2L identifier of a parameter key or signal: ``regimes/wet/R`` -> ``regimes.wet.R``."""
    name = ".".join(_NAME_CHARS.sub("_", part) for part in key.split("/"))
    return name if re.match(r"[A-Za-z_]", name) else "_" + name


@dataclass(frozen=True, slots=True)
class CalibrationCell:
    """One parameter in memory: ``count`` elements of ``element`` type from ``address``."""

    parameter: Parameter
    address: int
    element: str          # "f8" or "u4"
    count: int

    @property
    def key(self) -> str:
        return self.parameter.key

    @property
    def name(self) -> str:
        return a2l_name(self.parameter.key)

    @property
    def element_size(self) -> int:
        return struct.calcsize(_FORMATS[self.element])

    @property
    def size(self) -> int:
        return self.element_size * self.count

    @property
    def a2l_type(self) -> str:
        return _A2L_TYPES[self.element]

    def elements(self, value: Any) -> list[float | int]:
        """The element values of the parameter's JSON ``value``."""
        kind = self.parameter.kind
        if kind == WEIGHT:
            matrix = weight_matrix(value)
            return [float(matrix[i, j]) for i, j in UPPER_TRIANGLE]
        if kind == BOUNDS:
            return [float(v) for v in value]
        return [int(value)] if kind == PARAM_INTEGER else [float(value)]

    def encode(self, value: Any) -> bytes:
        fmt = _FORMATS[self.element]
        return b"".join(struct.pack(fmt, v) for v in self.elements(value))

    def decode(self, elements: Sequence[float | int], old: Any) -> Any:
        """The JSON value of ``elements``; a weight stays a diagonal ``[a, b, c]`` when it was
        one and its off-diagonal entries are still 0."""
        kind = self.parameter.kind
        if kind == WEIGHT:
            m = np.zeros((3, 3))
            for (i, j), v in zip(UPPER_TRIANGLE, elements):
                m[i, j] = m[j, i] = v
            off_diagonal_zero = not (m[0, 1] or m[0, 2] or m[1, 2])
            if off_diagonal_zero and _is_diagonal_form(old):
                return [float(m[0, 0]), float(m[1, 1]), float(m[2, 2])]
            return [[float(v) for v in row] for row in m]
        if kind == BOUNDS:
            return [float(v) for v in elements]
        return int(elements[0]) if kind == PARAM_INTEGER else float(elements[0])

    def unpack(self, data: bytes) -> list[float | int]:
        fmt = _FORMATS[self.element]
        return [struct.unpack_from(fmt, data, offset)[0] for offset in range(0, len(data), self.element_size)]


def weight_matrix(value: Any) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    return np.diag(arr) if arr.shape == (3,) else arr


def _is_diagonal_form(value: Any) -> bool:
    return isinstance(value, list) and len(value) == 3 and not any(isinstance(v, list) for v in value)


_CELL_SHAPE = {PARAM_NUMBER: ("f8", 1), PARAM_INTEGER: ("u4", 1), BOUNDS: ("f8", 2), WEIGHT: ("f8", 6)}


def calibration_layout(parameters: Mapping[str, Parameter]) -> tuple[CalibrationCell, ...]:
    """Every parameter of the table, in table order, 8-byte aligned from CALIBRATION_BASE."""
    cells, address, names = [], CALIBRATION_BASE, set()
    for parameter in parameters.values():
        element, count = _CELL_SHAPE[parameter.kind]
        cell = CalibrationCell(parameter, address, element, count)
        if cell.name in names:
            raise ValueError(f"parameter {parameter.key!r}: its A2L name {cell.name} is taken by another parameter")
        names.add(cell.name)
        cells.append(cell)
        address += (cell.size + 7) // 8 * 8
    return tuple(cells)


@dataclass(frozen=True, slots=True)
class MeasurementCell:
    """One telemetry signal in memory."""

    field: str                       # telemetry field name, "seq" and "t_s" included
    address: int
    element: str                     # "f4", "u4", "u1"
    kind: str                        # the telemetry schema type: number, integer, boolean, string
    unit: str
    description: str
    choices: tuple[tuple[int, str], ...] = ()    # enumerations: raw value -> name

    @property
    def name(self) -> str:
        return a2l_name(self.field)

    @property
    def size(self) -> int:
        return struct.calcsize(_FORMATS[self.element])

    @property
    def a2l_type(self) -> str:
        return _A2L_TYPES[self.element]

    @property
    def format(self) -> str:
        return _FORMATS[self.element]

    def raw(self, value: Any) -> float | int:
        """The number stored for the telemetry ``value`` (NaN for an unavailable number,
        the index of an enumeration's name, 0xFF for a name it does not know)."""
        if self.kind == STRING:
            for raw, name in self.choices:
                if name == value:
                    return raw
            return 0xFF
        if self.kind == NUMBER:
            return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else math.nan
        if self.kind == BOOLEAN:
            return 1 if value else 0
        return int(value) & 0xFFFFFFFF if isinstance(value, int) else 0


def measurement_layout(regime_names: Sequence[str]) -> tuple[MeasurementCell, ...]:
    """The telemetry signals the ECU serves over XCP, 4-byte aligned from MEASUREMENT_BASE.
    ``regime_names``: the regimes of the running configuration (the enumeration of
    ``regime`` and ``road_class``)."""
    regimes = tuple(enumerate([*regime_names, NO_COMPENSATION]))
    modes = tuple((int(m), m.name) for m in AscMode)
    cells, address = [], MEASUREMENT_BASE
    for f in ECU_TELEMETRY.fields:
        if f.name == "schema":
            continue
        choices: tuple[tuple[int, str], ...] = ()
        if f.type == NUMBER:
            element = "f4"
        elif f.type == INTEGER:
            element = "u4"
        elif f.type == BOOLEAN:
            element, choices = "u1", ((0, "false"), (1, "true"))
        elif f.type == STRING:
            element, choices = "u1", (modes if f.name == "mode" else regimes)
        else:
            continue   # lists of names: the bit field next to them carries the same
        cell = MeasurementCell(f.name, address, element, f.type, f.unit or "-", f.description, choices)
        cells.append(cell)
        address += (cell.size + 3) // 4 * 4
    return tuple(cells)


__all__ = ["ADDRESS_EXTENSION", "CALIBRATION_BASE", "CalibrationCell", "EVENT_CYCLE", "MEASUREMENT_BASE",
           "MeasurementCell", "UPPER_TRIANGLE", "a2l_name", "calibration_layout", "measurement_layout",
           "weight_matrix"]
