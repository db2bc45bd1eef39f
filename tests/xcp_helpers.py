"""pyxcp as the XCP master of the tests: building it for UDP or CAN, unlocking with the
documented key algorithm through pyxcp's low-level GET_SEED / UNLOCK."""

from __future__ import annotations

import logging
import struct

from antishuffle.xcp.seed_key import compute_key

CAL_PAG, DAQ = 0x01, 0x04


def _quiet() -> None:
    for name in ("pyxcp", "pyxcp.master", "pyxcp.transport"):
        logging.getLogger(name).setLevel(logging.WARNING)


def _application(transport: dict, layer: str, timeout_s: float, seed_n_key=None):
    """pyxcp's configuration, made the global one (its DAQ policies look it up), so that
    pyxcp never parses the test runner's command line."""
    from pyxcp.config import create_application_from_config, set_application

    _quiet()
    app = create_application_from_config({
        "General": {"disable_error_handling": True, "connect_retries": 0}, "Transport": transport})
    app.transport.layer = layer
    app.transport.timeout = timeout_s
    if seed_n_key is not None:       # pyxcp's cond_unlock calls it with (resource, seed)
        app.general.seed_n_key_function = seed_n_key
    set_application(app)
    return app


def udp_master(port: int, *, policy=None, timeout_s: float = 2.0, seed_n_key=None):
    """A pyxcp master for XCP on UDP at 127.0.0.1:``port`` (raises XCP errors as
    ``XcpResponseError`` instead of pyxcp's retry handler)."""
    from pyxcp.master import Master

    app = _application({"Eth": {"host": "127.0.0.1", "port": port, "protocol": "UDP"}}, "ETH", timeout_s, seed_n_key)
    return Master("eth", config=app, policy=policy)


def can_master(bus, command_id: int, response_id: int, *, policy=None, timeout_s: float = 2.0):
    """A pyxcp master for XCP on CAN over ``bus`` (a python-can bus the caller owns)."""
    from pyxcp.master import Master

    app = _application({"CAN": {"can_id_master": command_id, "can_id_slave": response_id}}, "CAN", timeout_s)
    return Master("can", config=app, policy=policy, transport_layer_interface=bus)


def unlock(master, secret: bytes, resource: int):
    """GET_SEED (first part and, if needed, the rest) and UNLOCK with the computed key."""
    reply = master.getSeed(0, resource)
    total = reply.length
    seed = bytes(reply.seed)[:total]
    while len(seed) < total:
        seed += bytes(master.getSeed(1, resource).seed)[:total - len(seed)]
    key = compute_key(secret, resource, seed)
    room = master.slaveProperties.maxCto - 2
    status = None
    for offset in range(0, len(key), room):
        status = master.unlock(len(key) - offset, key[offset:offset + room])
    return status


def read_f64(master, address: int) -> float:
    master.setMta(address)
    return struct.unpack("<d", master.fetch(8))[0]


def write_f64(master, address: int, value: float) -> None:
    """DOWNLOAD of one FLOAT64 in the master's packet size (over CAN: 6 + 2 bytes)."""
    master.setMta(address)
    data = struct.pack("<d", value)
    room = master.slaveProperties.maxCto - 2
    for offset in range(0, len(data), room):
        master.download(data[offset:offset + room])
