"""Load a TOML file into a pydantic model; every failure names the file, the key and why."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from antishuffle.errors import ConfigError

ModelT = TypeVar("ModelT", bound=BaseModel)

__all__ = ["ConfigError", "load_model", "read_toml", "validate_model"]


def read_toml(path: Path | str) -> dict[str, Any]:
    """Parse ``path`` as TOML; a missing file or a syntax error raises ``ConfigError``."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "", f"TOML syntax error: {exc}") from None


def _key_path(loc: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts)


def validate_model(model: type[ModelT], data: dict[str, Any], path: Path | str) -> ModelT:
    """Validate ``data`` (read from ``path``) against ``model``; raise ``ConfigError`` on the
    first problem, naming the key path (``regimes[1].R``) and pydantic's reason."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        reason = first["msg"]
        if first["type"] == "extra_forbidden":
            reason = "unknown key"
        elif first["type"] == "missing":
            reason = "missing required key"
        more = len(exc.errors()) - 1
        if more:
            reason += f" (and {more} more problem{'s' if more > 1 else ''})"
        raise ConfigError(path, _key_path(first["loc"]), reason) from None


def load_model(model: type[ModelT], path: Path | str) -> ModelT:
    """Read and validate a TOML file in one step."""
    return validate_model(model, read_toml(path), path)
