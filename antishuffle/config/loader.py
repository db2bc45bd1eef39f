"""Load a TOML file into a pydantic model; every problem is reported with its file, key and why.

Not the first problem only: a file with three mistakes gets a ``ConfigError`` listing three,
so that one edit fixes them all.  A file that names another file (``vehicle_file``,
``ecu_config``, ...) has it resolved against its own folder (``resolve_reference``), and a
missing one is reported against the naming file and key.
"""

from __future__ import annotations

import difflib
import json
import tomllib
import types
import typing
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from antishuffle.errors import ConfigError, ConfigProblem

ModelT = TypeVar("ModelT", bound=BaseModel)
T = TypeVar("T")

__all__ = ["ConfigError", "ConfigProblem", "key_path", "load_model", "load_referenced", "read_toml", "referenced_file",
           "resolve_reference", "validate_model", "validation_problems"]


def read_toml(path: Path | str) -> dict[str, Any]:
    """Parse ``path`` as TOML; a file that cannot be read, is not UTF-8 text or has a syntax
    error raises ``ConfigError``."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(path, "", "is a folder, not a TOML file") from None
    except OSError as exc:  # permission denied, I/O error, ...
        raise ConfigError(path, "", f"cannot read the file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:  # tomllib decodes the whole file first; a binary file lands here
        raise ConfigError(path, "", f"not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}); "
                                    "a TOML file is UTF-8: name the right file, or save it as UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "", f"TOML syntax error: {exc}") from None


def key_path(loc: Iterable[Any]) -> str:
    """A pydantic location as the key a user finds in the file: ``regimes[1].R``."""
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts)


def _as_toml(value: Any) -> str:
    """A value as it looks in a TOML file, for 'got ...' (tables and arrays by kind only)."""
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, (list, tuple)):
        return "an array"
    if isinstance(value, (str, bool, int, float)):
        return json.dumps(value)
    return repr(value)


def _section_model(model: type[BaseModel], loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The schema class of the section at ``loc`` inside ``model`` (None if not a model)."""
    annotation: Any = model
    for item in loc:
        while True:  # unwrap list[...], dict[str, ...], X | None down to a model
            origin = typing.get_origin(annotation)
            if origin in (list, tuple, dict):
                args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
                annotation = args[-1] if args else Any
            elif origin in (typing.Union, types.UnionType):
                models = [a for a in typing.get_args(annotation) if isinstance(a, type) and issubclass(a, BaseModel)]
                annotation = models[0] if models else Any
            else:
                break
        if isinstance(item, int) or not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            continue
        field = annotation.model_fields.get(item)
        if field is None:
            return None
        annotation = field.annotation
    return annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None


def _reason(model: type[BaseModel], error: dict[str, Any]) -> str:
    kind, loc = error["type"], tuple(error["loc"])
    if kind == "extra_forbidden":
        section = _section_model(model, loc[:-1])
        if section is None:
            return "unknown key"
        known = list(section.model_fields)
        close = difflib.get_close_matches(str(loc[-1]), known, n=1)
        return "unknown key" + (f" (did you mean '{close[0]}'?)" if close else f" (known: {', '.join(known)})")
    if kind == "missing":
        return "missing required key"
    reason = error["msg"].removeprefix("Value error, ")
    if kind.endswith(("_type", "_parsing")) or kind in ("literal_error", "enum"):
        reason += f", got {_as_toml(error['input'])}"
    return reason


def validation_problems(model: type[BaseModel], exc: ValidationError, path: Path | str) -> list[ConfigProblem]:
    """Every error of ``exc`` as a ``ConfigProblem`` of ``path``, in the file's order; two
    errors at one key (the members of a union) become one problem."""
    by_key: dict[str, list[str]] = {}
    for error in exc.errors(include_url=False):
        by_key.setdefault(key_path(error["loc"]), [])
        reason = _reason(model, error)
        if reason not in by_key[key_path(error["loc"])]:
            by_key[key_path(error["loc"])].append(reason)
    return [ConfigProblem(Path(path), key, "; ".join(reasons)) for key, reasons in by_key.items()]


def validate_model(model: type[ModelT], data: dict[str, Any], path: Path | str) -> ModelT:
    """Validate ``data`` (read from ``path``) against ``model``; on failure raise one
    ``ConfigError`` listing every problem with its key path (``regimes[1].R``) and reason."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError.of(validation_problems(model, exc, path)) from None


def load_model(model: type[ModelT], path: Path | str) -> ModelT:
    """Read and validate a TOML file in one step."""
    return validate_model(model, read_toml(path), path)


def resolve_reference(referrer: Path | str, key: str, value: str | Path) -> Path | ConfigProblem:
    """The file that ``referrer`` names as ``value`` under ``key``: an absolute path as is, a
    relative one read from the referrer's folder.  When it does not exist: the problem, named
    against the referrer and its key (the referenced file's own errors name that file)."""
    referrer = Path(referrer)
    target = (referrer.parent / Path(value).expanduser()).resolve()
    if target.is_file():
        return target
    state = "is a folder" if target.is_dir() else "does not exist"
    return ConfigProblem(referrer, key, f"'{value}' is {target}, which {state} (a relative path is read "
                                        f"from the folder of {referrer.name}; give an absolute path to use another)")


def referenced_file(referrer: Path | str, key: str, value: str | Path) -> Path:
    """``resolve_reference``, raising its problem as a ``ConfigError``."""
    found = resolve_reference(referrer, key, value)
    if isinstance(found, ConfigProblem):
        raise ConfigError.of([found])
    return found


def load_referenced(referrer: Path | str, key: str, value: str | Path, load: Callable[[Path], T],
                    problems: list[ConfigProblem]) -> T | None:
    """``load`` the file ``referrer`` names under ``key`` (``referenced_file``); on failure
    None, with the problems (the missing reference, or the file's own) added to ``problems``
    so that the caller reports them together with its other ones."""
    found = resolve_reference(referrer, key, value)
    if isinstance(found, ConfigProblem):
        problems.append(found)
        return None
    try:
        return load(found)
    except ConfigError as exc:
        problems.extend(exc.problems)
        return None
