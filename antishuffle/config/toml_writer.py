"""Write a configuration document back as TOML that ``tomllib`` reads equal.

A document is plain dicts and lists, as ``tomllib`` reads them; written as tables, arrays
of tables, and inline tables one level down.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from typing import Any


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot write the non-finite number {value!r}")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_value(key)


def dumps_toml(document: Mapping[str, Any], header: str = "") -> str:
    """The document as TOML that ``tomllib`` reads back equal (tables, arrays of tables,
    inline tables one level down), with ``header`` as a leading comment."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    scalars = {k: v for k, v in document.items()
               if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(i, dict) for i in v))}
    for k, v in scalars.items():
        lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in document.items():
        if k in scalars:
            continue
        tables = [v] if isinstance(v, dict) else v
        for table in tables:
            lines += ["", f"[{_toml_key(k)}]" if isinstance(v, dict) else f"[[{_toml_key(k)}]]"]
            lines += [f"{_toml_key(tk)} = {_toml_value(tv)}" for tk, tv in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"
