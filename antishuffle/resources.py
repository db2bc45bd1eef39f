"""Where the shipped data (the DBC, config/, the netns script) is: inside the wheel, or in the checkout."""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DATA = Path(__file__).resolve().parent / "_data"
_CHECKOUT = Path(__file__).resolve().parents[1]


def data_dir(name: str) -> Path:
    """Directory ``name`` ("config", "dbc" or "scripts"): the wheel's copy if installed, else the checkout's."""
    for base in (_PACKAGE_DATA, _CHECKOUT):
        candidate = base / name
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"shipped data directory '{name}' not found under {_PACKAGE_DATA} or {_CHECKOUT}")


def config_file(*parts: str) -> Path:
    """A file under the shipped config/ directory."""
    return data_dir("config").joinpath(*parts)


def script_file(name: str) -> Path:
    """A shipped script (``in-private-netns``): run it with ``sh``, a wheel may drop its mode bits."""
    return data_dir("scripts") / name
