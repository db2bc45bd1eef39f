"""Schema of the ECU's service config (config/services/ecu-*.toml): bus, task, telemetry, calibration, XCP."""

from __future__ import annotations

import ipaddress
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

from pydantic import Field

from antishuffle.config.loader import ConfigProblem, load_model, referenced_file, resolve_reference
from antishuffle.config.schema import KeyPath, StrictModel
from antishuffle.config.services import BusSection, TelemetrySection
from antishuffle.errors import raise_problems
from ecu.plausibility import PlausibilityLimits


class TaskSection(StrictModel):
    trigger: Literal["frame", "timer"] = Field(
        description="frame: run on the arrival of ESC_WheelSpeedFront; timer: on the ECU's own 20 ms clock")
    time_base: Literal["monotonic", "frames"] = Field(
        "monotonic", description="frames: one period per trigger frame (lockstep with a simulator)")
    deadline_margin_s: float = Field(0.005, ge=0.0, le=0.1,
                                     description="frame trigger: run anyway (inputs stale) after period + margin")
    input_timeout_cycles: float = Field(3.0, ge=1.0, le=50.0)
    recovery_s: float = Field(0.1, ge=0.0, le=10.0,
                              description="inputs valid this long before control resumes after a fault")
    realtime_priority: int = Field(0, ge=0, le=99, description="SCHED_FIFO priority; 0 = normal scheduling")
    cpu_affinity: tuple[int, ...] = Field((), strict=False, description=(
        "the CPUs the 20 ms task may run on (e.g. [1], the plant on another): a frame it sends then "
        "never wakes its receiver on its own CPU, where the receiver could preempt it; [] = any"))
    wake_early_us: int = Field(0, ge=0, le=5000, description=(
        "wake this long before the trigger (or the timer deadline) is due and, under SCHED_FIFO, wait "
        "for it polling, at most as long again after it: the cycle starts without the wake-up latency; "
        "0 = sleep; not used with time_base = frames"))
    prewarm: bool = Field(False, description=(
        "when woken early, run the cycle's code once on a twin fed the last cycle's frames, so that "
        "the real cycle finds it in the CPU caches (needs wake_early_us > 0)"))

    time_scale: float = Field(1.0, ge=1.0, le=1000.0,
                              description="monotonic time base: wall seconds per simulated second (> 1: slower "
                                          "than real time, e.g. for an emulated target); the numerics keep the period")

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        if self.prewarm and self.wake_early_us == 0:
            yield ("prewarm",), "prewarm = true needs wake_early_us > 0 (the time the twin runs in)"


class PlausibilitySection(StrictModel):
    """``[plausibility]``: limits of ecu/plausibility.py (defaults there)."""

    max_twist_rate_rad_s: float = Field(5.0, gt=0.0)
    max_wheel_spread_rad_s: float = Field(1.0, ge=0.0)
    max_wheel_spread_fraction: float = Field(0.1, ge=0.0, le=1.0)
    max_slip: float = Field(0.5, gt=0.0, le=1.0)
    max_engine_accel_rad_s2: float = Field(3000.0, gt=0.0)
    max_wheel_accel_rad_s2: float = Field(300.0, gt=0.0)
    stuck_frames: int = Field(10, ge=0, le=10000, description="0 disables stuck detection")

    def limits(self) -> PlausibilityLimits:
        return PlausibilityLimits(**self.model_dump())


class CalibrationSection(StrictModel):
    """``[calibration]``: online calibration over Zenoh (ecu/calibration/service.py).

    Off unless ``enabled``; read-only unless ``writes`` too.  Writes need a Zenoh config that
    listens only on mutual-TLS endpoints; Zenoh's access control, built from this section,
    lets only clients whose certificate CN is in ``writer_cert_common_names`` write.
    """

    enabled: bool = False
    writes: bool = Field(False, description="accept validated writes (printed at start)")
    zenoh_config: str = Field("../calibration/ecu-mtls.json5", description="relative to this file")
    writer_cert_common_names: tuple[str, ...] = Field((), strict=False, description="TLS client CNs allowed to write")
    interfaces: tuple[str, ...] = Field(("lo",), min_length=1, strict=False,
                                        description="network interfaces calibration clients may come in on")

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        if self.writes and not self.enabled:
            yield ("writes",), "writes = true needs enabled = true"
        if self.writes and not self.writer_cert_common_names:
            yield ("writer_cert_common_names",), "writes = true needs the identities allowed to write (certificate CNs)"

    def config_path(self, base: Path) -> Path:
        return (base / self.zenoh_config).resolve()


class XcpUdpSection(StrictModel):
    """``[xcp.udp]``: XCP on Ethernet (UDP), on a loopback address only."""

    enabled: bool = True
    host: str = Field("127.0.0.1", description="bind address; loopback only")
    port: int = Field(5555, ge=0, le=65535, description="UDP port (0: any free port, printed at start)")

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        try:
            loopback = ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            yield ("host",), f"host {self.host!r}: XCP on UDP binds a loopback address only (127.0.0.1)"


class XcpCanSection(StrictModel):
    """``[xcp.can]``: XCP on CAN, on the ECU's bus, with the DBC's XCP_Command / XCP_Response."""

    enabled: bool = False


class XcpSection(StrictModel):
    """``[xcp]``: the XCP slave for calibration tools (ecu/xcp_binding.py).

    Off unless ``enabled``; CAL/PAG and DAQ are locked until a master unlocks them with seed &
    key (the secret in ``key_file``); writes are refused (ERR_WRITE_PROTECTED) unless ``writes``.
    """

    enabled: bool = False
    writes: bool = Field(False, description="accept validated DOWNLOADs (printed at start)")
    key_file: str | None = Field(None, description="seed & key secret, relative to this file (scripts/gen-xcp-key)")
    udp: XcpUdpSection = XcpUdpSection()
    can: XcpCanSection = XcpCanSection()

    def cross_key_problems(self) -> Iterator[tuple[KeyPath, str]]:
        if self.writes and not self.enabled:
            yield ("writes",), "writes = true needs enabled = true"
        if self.enabled and not self.key_file:
            yield ("key_file",), "enabled = true needs key_file (the seed & key secret; make one with scripts/gen-xcp-key)"
        if self.enabled and not (self.udp.enabled or self.can.enabled):
            yield ("enabled",), "enabled = true needs [xcp.udp] or [xcp.can] enabled"

    def key_path(self, base: Path) -> Path:
        return (base / (self.key_file or "")).resolve()


class EcuServiceConfig(StrictModel):
    controller: str = Field("alqt", description="none | flqt-<regime> | alqt")
    ecu_config: str = Field("ecu.toml", description="controller tuning, relative to this file")
    bus: BusSection
    task: TaskSection
    telemetry: TelemetrySection = TelemetrySection()
    plausibility: PlausibilitySection = PlausibilitySection()
    calibration: CalibrationSection = CalibrationSection()
    xcp: XcpSection = XcpSection()


def load_ecu_service_config(path: Path | str) -> EcuServiceConfig:
    """Load and validate an ECU service config; the files it names (``ecu_config``, and the
    Zenoh configs of what is enabled) must exist, else every missing one is reported with
    its key."""
    cfg = load_model(EcuServiceConfig, path)
    references = [("ecu_config", cfg.ecu_config)]
    if cfg.telemetry.enabled:
        references.append(("telemetry.zenoh_config", cfg.telemetry.zenoh_config))
    if cfg.calibration.enabled:
        references.append(("calibration.zenoh_config", cfg.calibration.zenoh_config))
    raise_problems(found for key, value in references
                   if isinstance(found := resolve_reference(path, key, value), ConfigProblem))
    return cfg


def ecu_config_file(path: Path | str, cfg: EcuServiceConfig) -> Path:
    """The ecu.toml that the service config ``cfg`` (read from ``path``) names."""
    return referenced_file(path, "ecu_config", cfg.ecu_config)
