"""Writing an A2L file (ASAM MCD-2 MC, ASAP2 version 1.7.1) for an XCP slave.

``render(module)`` turns an ``A2lModule`` - characteristics (calibratable values),
measurements (signals), their conversions, memory segments and the XCP description of the
slave - into A2L text.  The XCP IF_DATA follows the structure of the ASAM XCP part 2
description (PROTOCOL_LAYER, DAQ with EVENT, XCP_ON_CAN, XCP_ON_UDP_IP, each transport with
its own PROTOCOL_LAYER and DAQ), declared by the file's own A2ML block below, which covers
exactly what this writer emits.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

A2L_VERSION = (1, 71)
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_.\[\]]*\Z")

# The A2ML of the IF_DATA "XCP" this writer emits (written for this project; keyword names and
# their order are those of the ASAM XCP description, so XCP tools read the blocks they know).
A2ML = r"""
    /begin A2ML
      struct Protocol_Layer {
        uint;  /* XCP protocol layer version, 0x0100 */
        uint;  /* T1 [ms] */
        uint;  /* T2 [ms] */
        uint;  /* T3 [ms] */
        uint;  /* T4 [ms] */
        uint;  /* T5 [ms] */
        uint;  /* T6 [ms] */
        uint;  /* T7 [ms] */
        uchar;  /* MAX_CTO */
        uint;  /* MAX_DTO */
        enum { "BYTE_ORDER_MSB_LAST" = 0, "BYTE_ORDER_MSB_FIRST" = 1 };
        enum { "ADDRESS_GRANULARITY_BYTE" = 1, "ADDRESS_GRANULARITY_WORD" = 2, "ADDRESS_GRANULARITY_DWORD" = 4 };
        taggedstruct {
          ("OPTIONAL_CMD" enum {
            "GET_COMM_MODE_INFO" = 0xFB, "GET_ID" = 0xFA, "GET_SEED" = 0xF8, "UNLOCK" = 0xF7,
            "SET_MTA" = 0xF6, "UPLOAD" = 0xF5, "SHORT_UPLOAD" = 0xF4, "SHORT_DOWNLOAD" = 0xED,
            "SET_CAL_PAGE" = 0xEB, "GET_CAL_PAGE" = 0xEA, "GET_PAG_PROCESSOR_INFO" = 0xE9,
            "CLEAR_DAQ_LIST" = 0xE3, "GET_DAQ_LIST_MODE" = 0xDF, "GET_DAQ_CLOCK" = 0xDC,
            "GET_DAQ_PROCESSOR_INFO" = 0xDA, "GET_DAQ_RESOLUTION_INFO" = 0xD9,
            "GET_DAQ_EVENT_INFO" = 0xD7, "FREE_DAQ" = 0xD6, "ALLOC_DAQ" = 0xD5, "ALLOC_ODT" = 0xD4,
            "ALLOC_ODT_ENTRY" = 0xD3
          })*;
          "SEED_AND_KEY_EXTERNAL_FUNCTION" char[256];
        };
      };
      struct Daq {
        enum { "STATIC" = 0, "DYNAMIC" = 1 };
        uint;  /* MAX_DAQ */
        uint;  /* MAX_EVENT_CHANNEL */
        uchar;  /* MIN_DAQ */
        enum { "OPTIMISATION_TYPE_DEFAULT" = 0 };
        enum { "ADDRESS_EXTENSION_FREE" = 0, "ADDRESS_EXTENSION_ODT" = 1, "ADDRESS_EXTENSION_DAQ" = 3 };
        enum { "IDENTIFICATION_FIELD_TYPE_ABSOLUTE" = 0, "IDENTIFICATION_FIELD_TYPE_RELATIVE_BYTE" = 1,
               "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD" = 2, "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD_ALIGNED" = 3 };
        enum { "GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE" = 1, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_WORD" = 2,
               "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DWORD" = 4, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DLONG" = 8 };
        uchar;  /* MAX_ODT_ENTRY_SIZE_DAQ */
        enum { "NO_OVERLOAD_INDICATION" = 0, "OVERLOAD_INDICATION_PID" = 1, "OVERLOAD_INDICATION_EVENT" = 2 };
        taggedstruct {
          "PRESCALER_SUPPORTED";
          block "TIMESTAMP_SUPPORTED" struct {
            uint;  /* ticks per unit */
            enum { "NO_TIME_STAMP" = 0, "SIZE_BYTE" = 1, "SIZE_WORD" = 2, "SIZE_DWORD" = 4 };
            enum { "UNIT_1NS" = 0, "UNIT_10NS" = 1, "UNIT_100NS" = 2, "UNIT_1US" = 3, "UNIT_10US" = 4,
                   "UNIT_100US" = 5, "UNIT_1MS" = 6, "UNIT_10MS" = 7, "UNIT_100MS" = 8, "UNIT_1S" = 9 };
            taggedstruct { "TIMESTAMP_FIXED"; };
          };
          (block "EVENT" struct {
            char[101];  /* name */
            char[9];  /* short name */
            uint;  /* channel number */
            enum { "DAQ" = 1, "STIM" = 2, "DAQ_STIM" = 3 };
            uchar;  /* MAX_DAQ_LIST */
            uchar;  /* TIME_CYCLE */
            uchar;  /* TIME_UNIT */
            uchar;  /* PRIORITY */
          })*;
        };
      };
      taggedstruct Common_Parameters {
        block "PROTOCOL_LAYER" struct Protocol_Layer;
        block "DAQ" struct Daq;
      };
      struct CAN_Parameters {
        uint;  /* XCP on CAN version, 0x0100 */
        taggedstruct {
          "CAN_ID_BROADCAST" ulong;
          "CAN_ID_MASTER" ulong;
          "CAN_ID_SLAVE" ulong;
          "BAUDRATE" ulong;
          "MAX_DLC_REQUIRED";
        };
        taggedstruct Common_Parameters;
      };
      struct UDP_IP_Parameters {
        uint;  /* XCP on UDP/IP version, 0x0100 */
        uint;  /* port */
        taggedunion {
          "HOST_NAME" char[256];
          "ADDRESS" char[15];
        };
        taggedstruct Common_Parameters;
      };
      block "IF_DATA" taggedunion if_data {
        "XCP" struct {
          taggedstruct Common_Parameters;
          taggedstruct {
            block "XCP_ON_CAN" struct CAN_Parameters;
            block "XCP_ON_UDP_IP" struct UDP_IP_Parameters;
          };
        };
      };
    /end A2ML"""


@dataclass(frozen=True, slots=True)
class CompuMethod:
    """A conversion: ``IDENTICAL`` (physical = raw, in ``unit``) or a verbal table."""

    name: str
    description: str
    unit: str
    choices: tuple[tuple[int, str], ...] = ()     # TAB_VERB when given

    @property
    def table_name(self) -> str:
        return f"{self.name}.table"


@dataclass(frozen=True, slots=True)
class Characteristic:
    name: str
    description: str
    address: int
    datatype: str                 # FLOAT64_IEEE, ULONG, ...
    compu: CompuMethod
    lower: float
    upper: float
    count: int = 1                # > 1: a VAL_BLK of count values


@dataclass(frozen=True, slots=True)
class Measurement:
    name: str
    description: str
    address: int
    datatype: str                 # FLOAT32_IEEE, ULONG, UBYTE
    compu: CompuMethod
    lower: float
    upper: float


@dataclass(frozen=True, slots=True)
class MemorySegment:
    name: str
    description: str
    kind: str                     # DATA (calibration) or VARIABLES (measurements)
    address: int
    size: int


@dataclass(frozen=True, slots=True)
class XcpEvent:
    name: str
    short_name: str               # at most 8 characters
    channel: int
    cycle_ms: int


@dataclass(frozen=True, slots=True)
class XcpLimits:
    max_cto: int
    max_dto: int


@dataclass(frozen=True, slots=True)
class XcpDescription:
    """The slave as ``antishuffle.xcp.slave`` implements it, on its transports."""

    events: tuple[XcpEvent, ...]
    optional_commands: tuple[str, ...]
    max_daq: int
    can: tuple[int, int, int] | None = None        # (CAN_ID_MASTER, CAN_ID_SLAVE, BAUDRATE)
    udp: tuple[str, int] | None = None             # (address, port)
    can_limits: XcpLimits = XcpLimits(8, 8)
    udp_limits: XcpLimits = XcpLimits(255, 1400)
    timeout_ms: int = 1000                         # T1: a command's answer


@dataclass(frozen=True, slots=True)
class Group:
    name: str
    description: str
    characteristics: tuple[str, ...] = ()
    measurements: tuple[str, ...] = ()


@dataclass(frozen=True)
class A2lModule:
    project: str
    module: str
    description: str
    version: str
    characteristics: Sequence[Characteristic]
    measurements: Sequence[Measurement]
    segments: Sequence[MemorySegment]
    xcp: XcpDescription
    groups: Sequence[Group] = field(default_factory=tuple)


def _text(value: str) -> str:
    """An A2L string: ASCII, quotes and backslashes escaped, one line."""
    clean = value.encode("ascii", "replace").decode("ascii").replace("\\", "\\\\").replace('"', '\\"')
    return '"' + " ".join(clean.split()) + '"'


def _name(value: str) -> str:
    if not _IDENTIFIER.match(value):
        raise ValueError(f"{value!r} is not an A2L identifier (A-Z a-z 0-9 _ . [ ], not starting with a digit)")
    return value


def _number(value: float) -> str:
    if isinstance(value, int) or (math.isfinite(value) and value == int(value) and abs(value) < 1e15):
        return str(int(value))
    return repr(float(value))


_RECORD_LAYOUTS = {"FLOAT64_IEEE": "RL.FLOAT64", "FLOAT32_IEEE": "RL.FLOAT32", "ULONG": "RL.ULONG",
                   "UBYTE": "RL.UBYTE"}


def _protocol_layer(limits: XcpLimits, xcp: XcpDescription, indent: str) -> list[str]:
    lines = [f"{indent}/begin PROTOCOL_LAYER",
             f"{indent}  0x0100 {xcp.timeout_ms} {xcp.timeout_ms} 0 0 0 0 0 {limits.max_cto} {limits.max_dto} "
             "BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE"]
    lines += [f"{indent}  OPTIONAL_CMD {command}" for command in xcp.optional_commands]
    return lines + [f"{indent}/end PROTOCOL_LAYER"]


def _daq(limits: XcpLimits, xcp: XcpDescription, indent: str) -> list[str]:
    max_entry = min(255, limits.max_dto - 1)
    lines = [f"{indent}/begin DAQ",
             f"{indent}  DYNAMIC {xcp.max_daq} {len(xcp.events)} 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE "
             f"IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE {max_entry} NO_OVERLOAD_INDICATION",
             f"{indent}  PRESCALER_SUPPORTED",
             f"{indent}  /begin TIMESTAMP_SUPPORTED 1 SIZE_DWORD UNIT_1US /end TIMESTAMP_SUPPORTED"]
    for event in xcp.events:
        if len(event.short_name) > 8:
            raise ValueError(f"event short name {event.short_name!r} is longer than 8 characters")
        lines.append(f"{indent}  /begin EVENT {_text(event.name)} {_text(event.short_name)} {event.channel} DAQ 255 "
                     f"{event.cycle_ms} 6 0 /end EVENT")
    return lines + [f"{indent}/end DAQ"]


def _if_data(xcp: XcpDescription) -> list[str]:
    i = "    "
    default = xcp.can_limits if xcp.can is not None else xcp.udp_limits
    lines = [f"{i}/begin IF_DATA XCP"]
    lines += _protocol_layer(default, xcp, i + "  ") + _daq(default, xcp, i + "  ")
    if xcp.can is not None:
        master, slave, baudrate = xcp.can
        lines += [f"{i}  /begin XCP_ON_CAN 0x0100",
                  f"{i}    CAN_ID_MASTER 0x{master:X}", f"{i}    CAN_ID_SLAVE 0x{slave:X}",
                  f"{i}    BAUDRATE {baudrate}", f"{i}    MAX_DLC_REQUIRED"]
        lines += _protocol_layer(xcp.can_limits, xcp, i + "    ") + _daq(xcp.can_limits, xcp, i + "    ")
        lines.append(f"{i}  /end XCP_ON_CAN")
    if xcp.udp is not None:
        address, port = xcp.udp
        lines.append(f"{i}  /begin XCP_ON_UDP_IP 0x0100 {port} ADDRESS {_text(address)}")
        lines += _protocol_layer(xcp.udp_limits, xcp, i + "    ") + _daq(xcp.udp_limits, xcp, i + "    ")
        lines.append(f"{i}  /end XCP_ON_UDP_IP")
    return lines + [f"{i}/end IF_DATA"]


def render(module: A2lModule) -> str:
    """The A2L text of ``module``."""
    i = "    "
    compus: dict[str, CompuMethod] = {}
    for item in (*module.characteristics, *module.measurements):
        known = compus.setdefault(item.compu.name, item.compu)
        if known != item.compu:
            raise ValueError(f"two conversions named {item.compu.name!r}")
    out = [f"ASAP2_VERSION {A2L_VERSION[0]} {A2L_VERSION[1]}",
           f"/begin PROJECT {_name(module.project)} {_text(module.description)}",
           f"  /begin HEADER {_text(module.description)} VERSION {_text(module.version)} /end HEADER",
           f"  /begin MODULE {_name(module.module)} {_text(module.description)}",
           A2ML,
           f"{i}/begin MOD_COMMON \"\" BYTE_ORDER MSB_LAST ALIGNMENT_BYTE 1 ALIGNMENT_WORD 1 ALIGNMENT_LONG 1 "
           "ALIGNMENT_FLOAT32_IEEE 1 ALIGNMENT_FLOAT64_IEEE 1 ALIGNMENT_INT64 1 /end MOD_COMMON",
           f"{i}/begin MOD_PAR {_text(module.description)}",
           f"{i}  VERSION {_text(module.version)}"]
    for segment in module.segments:
        out.append(f"{i}  /begin MEMORY_SEGMENT {_name(segment.name)} {_text(segment.description)} {segment.kind} RAM "
                   f"INTERN 0x{segment.address:X} 0x{segment.size:X} -1 -1 -1 -1 -1 /end MEMORY_SEGMENT")
    out.append(f"{i}/end MOD_PAR")
    out += _if_data(module.xcp)
    for datatype, layout in _RECORD_LAYOUTS.items():
        out.append(f"{i}/begin RECORD_LAYOUT {layout} FNC_VALUES 1 {datatype} ROW_DIR DIRECT /end RECORD_LAYOUT")
    for compu in compus.values():
        if compu.choices:
            out.append(f"{i}/begin COMPU_METHOD {_name(compu.name)} {_text(compu.description)} TAB_VERB \"%3.0\" "
                       f"{_text(compu.unit)} COMPU_TAB_REF {_name(compu.table_name)} /end COMPU_METHOD")
            pairs = " ".join(f"{raw} {_text(label)}" for raw, label in compu.choices)
            out.append(f"{i}/begin COMPU_VTAB {_name(compu.table_name)} {_text(compu.description)} TAB_VERB "
                       f"{len(compu.choices)} {pairs} DEFAULT_VALUE \"unknown\" /end COMPU_VTAB")
        else:
            out.append(f"{i}/begin COMPU_METHOD {_name(compu.name)} {_text(compu.description)} IDENTICAL \"%12.6\" "
                       f"{_text(compu.unit)} /end COMPU_METHOD")
    for c in module.characteristics:
        kind = "VAL_BLK" if c.count > 1 else "VALUE"
        out += [f"{i}/begin CHARACTERISTIC {_name(c.name)} {_text(c.description)}",
                f"{i}  {kind} 0x{c.address:X} {_RECORD_LAYOUTS[c.datatype]} 0 {c.compu.name} "
                f"{_number(c.lower)} {_number(c.upper)}"]
        if c.count > 1:
            out.append(f"{i}  MATRIX_DIM {c.count}")
        out += [f"{i}  PHYS_UNIT {_text(c.compu.unit)}", f"{i}/end CHARACTERISTIC"]
    for m in module.measurements:
        out += [f"{i}/begin MEASUREMENT {_name(m.name)} {_text(m.description)}",
                f"{i}  {m.datatype} {m.compu.name} 0 0 {_number(m.lower)} {_number(m.upper)}",
                f"{i}  ECU_ADDRESS 0x{m.address:X}", f"{i}  PHYS_UNIT {_text(m.compu.unit)}",
                f"{i}/end MEASUREMENT"]
    for group in module.groups:
        out.append(f"{i}/begin GROUP {_name(group.name)} {_text(group.description)} ROOT")
        if group.characteristics:
            out.append(f"{i}  /begin REF_CHARACTERISTIC {' '.join(group.characteristics)} /end REF_CHARACTERISTIC")
        if group.measurements:
            out.append(f"{i}  /begin REF_MEASUREMENT {' '.join(group.measurements)} /end REF_MEASUREMENT")
        out.append(f"{i}/end GROUP")
    out += ["  /end MODULE", "/end PROJECT", ""]
    return "\n".join(out)


__all__ = ["A2ML", "A2lModule", "Characteristic", "CompuMethod", "Group", "Measurement", "MemorySegment",
           "XcpDescription", "XcpEvent", "XcpLimits", "render"]
