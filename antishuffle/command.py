"""One command module as a process: its parser, one BLAS thread, one-line errors.

A command module has ``add_arguments(parser)`` and ``run(args) -> int`` and its docstring
is its ``--help`` text.  ``antishuffle <command>`` (antishuffle/apps/cli.py) and the
services' own ``python -m ecu`` / ``python -m plant_sim`` run theirs through ``execute``,
so that every entry point reports the same errors the same way: a configuration or
``--fault`` error is one line per problem and exit code 2, Ctrl-C is exit code 130, never a traceback.
A reader that closes the output early (``antishuffle timing LOG | head``) ends the command
quietly with exit code 141, as a process killed by SIGPIPE (``run_cli`` for the other entry
points).  The command's ``finally`` blocks run first: its logs are closed as on any exit.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import sys
from collections.abc import Callable, Sequence
from types import ModuleType

from antishuffle.errors import USER_ERRORS

CLOSED_PIPE_EXIT = 128 + signal.SIGPIPE
"""Exit code when the reader of stdout or stderr went away: the shell's code for SIGPIPE."""


def command_parser(module: ModuleType, prog: str) -> argparse.ArgumentParser:
    """The parser of ``module``: its docstring as description, its ``add_arguments``."""
    parser = argparse.ArgumentParser(prog=prog, description=module.__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    module.add_arguments(parser)
    return parser


def execute(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """``handler(args)`` with BLAS pinned to one thread; user errors as one line."""
    # threadpoolctl: 25-40 ms of imports (2-3x python -c pass), paid when a command runs, not for --help
    from antishuffle.runtime import limit_blas_threads

    limit_blas_threads()
    try:
        return run_cli(handler, args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        for error, prefix in USER_ERRORS:
            if isinstance(exc, error):
                # one line per problem, each complete (a config error lists every problem found)
                for line in str(exc).splitlines() or [""]:
                    print(f"{prefix}: {line}", file=sys.stderr)
                return 2
        raise


def run_module(module: ModuleType, prog: str, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default: the process's) with ``module``'s parser and run it."""
    return run_cli(lambda: execute(module.run, command_parser(module, prog).parse_args(argv)))


def run_cli(main: Callable[..., int | None], *args) -> int | None:
    """``main(*args)``, its output flushed; if the reader of stdout or stderr has gone away
    (``| head``), ``CLOSED_PIPE_EXIT`` without a traceback.  A broken pipe that is not a
    standard stream's (a socket's) is an error like any other: it propagates."""
    try:
        code = main(*args)
        sys.stdout.flush()      # the last buffered lines: a closed pipe shows here, not at exit
        return code
    except SystemExit:          # argparse's --help or usage error: its text may meet a closed pipe too
        try:
            sys.stdout.flush()
        except BrokenPipeError:
            if not _silence_closed_std_streams():
                raise
        raise
    except BrokenPipeError:
        if _silence_closed_std_streams():
            return CLOSED_PIPE_EXIT
        raise


def _reader_gone(stream) -> bool:
    """The write end of a pipe whose reader has closed it (Linux and macOS poll it as an error)."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    poller = select.poll()
    poller.register(fd, select.POLLOUT)
    return any(events & select.POLLERR for _, events in poller.poll(0))


def _silence_closed_std_streams() -> bool:
    """Point stdout and stderr, where their reader has gone, at /dev/null: what is still
    buffered is dropped there instead of failing again when the interpreter exits.  True if
    any was."""
    closed = [stream for stream in (sys.stdout, sys.stderr) if _reader_gone(stream)]
    for stream in closed:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    return bool(closed)
