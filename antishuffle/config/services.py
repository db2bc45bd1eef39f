"""Config sections both services share: the bus and the telemetry."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationInfo, field_validator

from antishuffle.config.schema import StrictModel
from antishuffle.netns import udp_multicast_group_problem


class BusSection(StrictModel):
    """``[bus]``: passed to ``antishuffle.bus.open_bus`` (python-can's own keys)."""

    interface: Literal["socketcan", "udp_multicast", "virtual"]
    channel: str = Field(min_length=1)
    port: int | None = Field(None, ge=1, le=65535, description="udp_multicast only")

    @field_validator("channel")
    @classmethod
    def _a_group_for_udp_multicast(cls, channel: str, info: ValidationInfo) -> str:
        # here, not only when the bus opens: the error names the file and the key
        problem = udp_multicast_group_problem(channel) if info.data.get("interface") == "udp_multicast" else None
        if problem is not None:
            raise ValueError(problem)
        return channel

    def as_mapping(self) -> dict[str, Any]:
        cfg: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.port is not None:
            cfg["port"] = self.port
        return cfg


class TelemetrySection(StrictModel):
    """``[telemetry]``: Zenoh publishing; off unless enabled."""

    enabled: bool = False
    zenoh_config: str = Field("zenoh/peer-connect.json5", description="relative to the config file")

    def config_path(self, base: Path) -> Path:
        return (base / self.zenoh_config).resolve()
