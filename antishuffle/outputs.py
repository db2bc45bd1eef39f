"""The output paths of a command, checked before it does its work.

``check_outputs`` refuses an output that is one of the command's inputs (``convert`` IN
OUT, ``replay LOG --out LOG``, ``timing LOG --json LOG``: the input would be overwritten) or
another of its outputs, through ``./``, symlinks and hard links alike, and one it cannot
write (a directory, a path below a file, a place that takes no files such as /proc): the
user hears it in one line before the work, not as a traceback after it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from antishuffle.errors import UnusableFileError


def _same_file(a: Path, b: Path) -> bool:
    if a.resolve() == b.resolve():      # ./x and x, a symlink and its target
        return True
    return a.exists() and b.exists() and os.path.samefile(a, b)   # hard links


def check_outputs(inputs: Mapping[str, Path | None], outputs: Mapping[str, Path | None]) -> None:
    """Raise ``UnusableFileError`` for the first output (name -> path; None: not asked
    for) that is an input or an earlier output.  The names are as the user wrote them
    (``IN``, ``--out``), so the message says which argument to change."""
    seen = {name: path for name, path in inputs.items() if path is not None}
    for name, path in outputs.items():
        if path is None:
            continue
        for other, taken in seen.items():
            if _same_file(path, taken):
                clash = (f"the input {other}: it would be overwritten" if other in inputs
                         else f"also {other}: one would overwrite the other")
                raise UnusableFileError(f"{name} {path} is {clash}; give {name} another file")
        seen[name] = path
        _check_writable(name, path)


def _check_writable(name: str, path: Path) -> None:
    """Create ``path``'s directories and open ``path`` for appending, as its writer will
    (nothing of an existing file changes; a new one is removed again): only trying tells,
    e.g. root may write everywhere by its permissions, but /proc takes no new file."""
    if path.is_dir():
        raise UnusableFileError(f"{name} {path} is a directory; give {name} a file name")
    blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise UnusableFileError(f"{name} {path}: {blocking} is a file, not a directory; "
                                f"give {name} a path in a directory")
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("ab"):
            pass
    except OSError as exc:
        raise UnusableFileError(f"{name} {path}: cannot write it ({exc.strerror or exc}); "
                                f"give {name} a path in a writable directory") from None
    if not existed:
        path.unlink()
