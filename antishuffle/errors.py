"""The errors a user can fix, which every command reports as one line (exit code 2).

No third-party import here: the command line catches these before it has loaded anything.
"""

from __future__ import annotations

from pathlib import Path


class ConfigError(ValueError):
    """A configuration file is unreadable, malformed or invalid.

    ``path`` is the file, ``key`` the dotted key path (empty for a syntax error),
    ``reason`` what is wrong.
    """

    def __init__(self, path: Path | str, key: str, reason: str) -> None:
        self.path = Path(path)
        self.key = key
        self.reason = reason
        where = f"{self.path}: key '{key}'" if key else f"{self.path}"
        super().__init__(f"{where}: {reason}")


class FaultSpecError(ValueError):
    """A ``--fault KIND:MESSAGE[:PARAM][@START-END]`` that cannot be parsed."""


# (error class, the prefix of its one-line report)
USER_ERRORS: tuple[tuple[type[Exception], str], ...] = (
    (ConfigError, "configuration error"),
    (FaultSpecError, "error"),
)
