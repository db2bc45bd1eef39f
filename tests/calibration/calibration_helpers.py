"""Helpers of the calibration tests: Zenoh configs on free ports, and the in-process bus loop with a calibration exchange attached to the ECU."""

from __future__ import annotations

import json
import socket
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from antishuffle.apps import bus_loop
from ecu.service import EcuService

NO_SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_json5(path: Path, config: Mapping[str, Any]) -> Path:
    path.write_text(json.dumps(config, indent=2))
    return path


def ecu_config(certs: Path, port: int, *, tls: bool = True, mtls: bool = True) -> dict[str, Any]:
    """The ECU side: a peer listening on 127.0.0.1:port (tls unless told otherwise)."""
    config: dict[str, Any] = {"mode": "peer", "listen": {"endpoints": [f"{'tls' if tls else 'tcp'}/127.0.0.1:{port}"]},
                              "connect": {"endpoints": []}, "scouting": NO_SCOUTING}
    if tls:
        config["transport"] = {"link": {"tls": {
            "root_ca_certificate": str(certs / "ca.pem"), "listen_certificate": str(certs / "ecu.pem"),
            "listen_private_key": str(certs / "ecu-key.pem"), "enable_mtls": mtls}}}
    return config


def client_config(certs: Path, port: int, identity: str | None, *, tls: bool = True,
                  timeout_ms: int = 1500) -> dict[str, Any]:
    """A client of the ECU's calibration endpoint with the certificate ``identity`` (a CN
    made by gen-test-certs), or with none."""
    config: dict[str, Any] = {"mode": "client",
                              "connect": {"endpoints": [f"{'tls' if tls else 'tcp'}/127.0.0.1:{port}"],
                                          "timeout_ms": timeout_ms},
                              "listen": {"endpoints": []}, "scouting": NO_SCOUTING}
    if tls:
        link: dict[str, Any] = {"root_ca_certificate": str(certs / "ca.pem")}
        if identity is not None:
            link.update(connect_certificate=str(certs / f"{identity}.pem"),
                        connect_private_key=str(certs / f"{identity}-key.pem"), enable_mtls=True)
        config["transport"] = {"link": {"tls": link}}
    return config


def run_with_calibration(monkeypatch, exchange, *args, on_service: Callable[[EcuService], None] | None = None,
                         **kwargs) -> tuple[bus_loop.BusRun, EcuService]:
    """``run_over_bus(*args, **kwargs)`` with ``exchange`` attached to the ECU service it builds."""
    built: list[EcuService] = []

    def factory(**service_kwargs: Any) -> EcuService:
        service = EcuService(**service_kwargs, calibration=exchange)
        built.append(service)
        if on_service is not None:
            on_service(service)
        return service

    monkeypatch.setattr(bus_loop, "EcuService", factory)
    run = bus_loop.run_over_bus(*args, **kwargs)
    return run, built[0]
