"""The errors a user can fix, which every command reports one line per problem (exit code 2).

No third-party import here: the command line catches these before it has loaded anything.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import NamedTuple


class ConfigProblem(NamedTuple):  # not a dataclass: its import costs --help ~30 ms
    """One thing wrong in a configuration file: the file, the dotted key path (empty for the
    file as a whole, e.g. a syntax error) and what is wrong."""

    path: Path
    key: str
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: key '{self.key}': {self.reason}" if self.key else f"{self.path}: {self.reason}"


class ConfigError(ValueError):
    """A configuration file is unreadable, malformed or invalid.

    It carries every problem found (``problems``), each with its file, key and reason, one
    line each in the message.  ``path``, ``key`` and ``reason`` are those of the first.
    """

    def __init__(self, path: Path | str, key: str, reason: str) -> None:
        self._set((ConfigProblem(Path(path), key, reason),))

    @classmethod
    def of(cls, problems: Iterable[ConfigProblem]) -> ConfigError:
        """One error listing every problem of ``problems`` (at least one), in order."""
        listed = tuple(problems)
        if not listed:
            raise ValueError("a ConfigError needs at least one problem")
        error = cls.__new__(cls)
        error._set(listed)
        return error

    def _set(self, problems: tuple[ConfigProblem, ...]) -> None:
        self.problems = problems
        self.path, self.key, self.reason = problems[0].path, problems[0].key, problems[0].reason
        super().__init__("\n".join(str(problem) for problem in problems))

    def __reduce__(self):  # picklable (a batch worker's error reaches its parent)
        return _rebuild, (type(self), self.problems)


def _rebuild(cls: type[ConfigError], problems: tuple[ConfigProblem, ...]) -> ConfigError:
    return cls.of(problems)


def raise_problems(problems: Iterable[ConfigProblem]) -> None:
    """Raise one ``ConfigError`` listing ``problems``; nothing when there are none."""
    listed = tuple(problems)
    if listed:
        raise ConfigError.of(listed)


class FaultSpecError(ValueError):
    """A ``--fault KIND:MESSAGE[:PARAM][@START-END]`` that cannot be parsed."""


class BusConfigError(ValueError):
    """A bus configuration that cannot be opened as given (interface, channel, options);
    the message says what to use."""


class BusUnavailableError(RuntimeError):
    """The bus a service process was asked for cannot be opened here, or could never reach
    another process; the message says what to use instead."""


class NamespaceError(BusUnavailableError):
    """``udp_multicast`` asked for in a network namespace that has interfaces other than loopback."""


class UnusableFileError(ValueError):
    """A file a command cannot use: an output path that is one of its inputs (or another of
    its outputs), or that cannot be written; an input without CAN frames.  The message
    names the file and the fix."""


# (error class, the prefix of each line of its report)
USER_ERRORS: tuple[tuple[type[Exception], str], ...] = (
    (ConfigError, "configuration error"),
    (FaultSpecError, "error"),
    (BusConfigError, "bus error"),
    (BusUnavailableError, "bus error"),
    (UnusableFileError, "error"),
)
