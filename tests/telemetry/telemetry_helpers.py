"""Helpers of the telemetry tests: free loopback ports, sessions from the shipped configs,
example payloads.

Every session here comes from the shipped config files with only the port overridden, so
the tests also cover config/zenoh/.  Nothing leaves 127.0.0.1: scouting is off and every
endpoint is tcp/127.0.0.1:<port>.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from antishuffle.telemetry.session import TelemetrySession, open_session, shipped_config


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind to port 0, then release)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.01) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` has passed; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() >= deadline:
            return predicate()
        time.sleep(interval_s)
    return True


def listening_session(port: int) -> TelemetrySession:
    return open_session(shipped_config("peer-listen.json5"),
                        overrides={"listen/endpoints": [f"tcp/127.0.0.1:{port}"]})


def connecting_session(port: int, config_name: str = "peer-connect.json5") -> TelemetrySession:
    return open_session(shipped_config(config_name),
                        overrides={"connect/endpoints": [f"tcp/127.0.0.1:{port}"]})


def example_fields() -> dict[str, dict[str, object]]:
    """Plausible fields (everything but the header) of each stream."""
    return {
        "ecu/telemetry": {
            "engine_speed_rad_s": 210.0, "wheel_speed_rad_s": 24.1, "vehicle_speed_m_s": 7.6,
            "demand_torque_nm": 120.0, "est_engine_speed_rad_s": 209.8,
            "est_wheel_speed_rad_s": 24.05, "est_shaft_twist_rad": 0.012,
            "est_vehicle_speed_m_s": 7.58, "slope_estimate": 31.5, "road_class": "dry",
            "regime": "high_grip", "compensation_nm": -4.2, "applied_compensation_nm": -3.9,
            "torque_measured": True, "active": True, "mode": "run",
            "compute_time_us": 850.0, "rx_tx_latency_us": 1210.0, "fault_flags": 0, "faults": [], "invalid_inputs": [],
        },
        "ecu/status": {
            "road_class": "wet", "slope_estimate": 12.0, "fault_flags": 5,
            "faults": ["wheel_speed_timeout", "counter_error"], "overrun_count": 1, "cycles": 5000, "calibration_changes": 0,
        },
        "plant/truth": {
            "engine_speed_rad_s": 210.2, "wheel_speed_rad_s": 24.12, "shaft_twist_rad": 0.0118,
            "vehicle_speed_m_s": 7.61, "accel_m_s2": 1.3, "road": "dry", "true_slope": 32.0,
            "slip_ratio": 0.021, "engine_torque_nm": 115.8, "demand_torque_nm": 120.0,
            "compensation_applied_nm": -4.2,
        },
    }
