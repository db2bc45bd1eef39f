"""XCP (ASAM MCD-1 XCP 1.x) protocol-layer constants: command codes, packet identifiers,
error codes, resources.  Plain data; the command processor is ``antishuffle.xcp.slave``.

Every multi-byte field on the wire is Intel (little-endian) byte order, the byte order this
slave announces in CONNECT; the address granularity is one byte.
"""

from __future__ import annotations

import enum

XCP_VERSION = 0x01          # protocol layer version (major) announced in CONNECT
TRANSPORT_VERSION = 0x01    # transport layer version (major) announced in CONNECT

# Packet identifiers of slave -> master packets (the first byte); 0x00..0xFB are DAQ PIDs.
PID_RES = 0xFF    # positive response
PID_ERR = 0xFE    # error
PID_EV = 0xFD     # event
PID_SERV = 0xFC   # service request
MAX_DAQ_PID = 0xFB


class Command(enum.IntEnum):
    """The command codes this slave knows (first byte of a master -> slave packet)."""

    CONNECT = 0xFF
    DISCONNECT = 0xFE
    GET_STATUS = 0xFD
    SYNCH = 0xFC
    GET_COMM_MODE_INFO = 0xFB
    GET_ID = 0xFA
    GET_SEED = 0xF8
    UNLOCK = 0xF7
    SET_MTA = 0xF6
    UPLOAD = 0xF5
    SHORT_UPLOAD = 0xF4
    DOWNLOAD = 0xF0
    SHORT_DOWNLOAD = 0xED
    SET_CAL_PAGE = 0xEB
    GET_CAL_PAGE = 0xEA
    GET_PAG_PROCESSOR_INFO = 0xE9
    CLEAR_DAQ_LIST = 0xE3
    SET_DAQ_PTR = 0xE2
    WRITE_DAQ = 0xE1
    SET_DAQ_LIST_MODE = 0xE0
    GET_DAQ_LIST_MODE = 0xDF
    START_STOP_DAQ_LIST = 0xDE
    START_STOP_SYNCH = 0xDD
    GET_DAQ_CLOCK = 0xDC
    GET_DAQ_PROCESSOR_INFO = 0xDA
    GET_DAQ_RESOLUTION_INFO = 0xD9
    GET_DAQ_EVENT_INFO = 0xD7
    FREE_DAQ = 0xD6
    ALLOC_DAQ = 0xD5
    ALLOC_ODT = 0xD4
    ALLOC_ODT_ENTRY = 0xD3


class ErrorCode(enum.IntEnum):
    """XCP error codes (second byte of an ERR packet)."""

    ERR_CMD_SYNCH = 0x00          # the answer to SYNCH
    ERR_CMD_BUSY = 0x10
    ERR_DAQ_ACTIVE = 0x11
    ERR_CMD_UNKNOWN = 0x20        # unknown or not implemented command
    ERR_CMD_SYNTAX = 0x21         # packet too short, bad field
    ERR_OUT_OF_RANGE = 0x22       # valid syntax, parameter out of range (e.g. a value outside its limits)
    ERR_WRITE_PROTECTED = 0x23    # the memory is read-only (measurements; writes disabled)
    ERR_ACCESS_DENIED = 0x24      # the memory is not accessible (no parameter at that address)
    ERR_ACCESS_LOCKED = 0x25      # the resource needs seed & key first (or the key was wrong)
    ERR_PAGE_NOT_VALID = 0x26
    ERR_MODE_NOT_VALID = 0x27
    ERR_SEGMENT_NOT_VALID = 0x28
    ERR_SEQUENCE = 0x29           # commands in the wrong order
    ERR_DAQ_CONFIG = 0x2A         # the DAQ configuration is not valid
    ERR_MEMORY_OVERFLOW = 0x30    # more DAQ lists, ODTs or entries than the slave holds
    ERR_GENERIC = 0x31


class Resource(enum.IntFlag):
    """Resource bits of CONNECT (available) and GET_STATUS / UNLOCK (protected)."""

    CAL_PAG = 0x01
    DAQ = 0x04
    STIM = 0x08
    PGM = 0x10
    DBG = 0x20


class XcpError(Exception):
    """A command the slave refuses: answered with ``ERR <code>``; ``reason`` says why (logs)."""

    def __init__(self, code: ErrorCode, reason: str = "") -> None:
        self.code = ErrorCode(code)
        self.reason = reason
        super().__init__(f"{self.code.name}: {reason}" if reason else self.code.name)


# Event-channel time units (GET_DAQ_EVENT_INFO, A2L EVENT): 10^(unit - 9) s for unit 0..9.
TIME_UNIT_1US = 3
TIME_UNIT_1MS = 6


__all__ = ["Command", "ErrorCode", "MAX_DAQ_PID", "PID_ERR", "PID_EV", "PID_RES", "PID_SERV", "Resource",
           "TIME_UNIT_1MS", "TIME_UNIT_1US", "TRANSPORT_VERSION", "XCP_VERSION", "XcpError"]
