"""One command module as a process: its parser, one BLAS thread, one-line errors.

A command module has ``add_arguments(parser)`` and ``run(args) -> int`` and its docstring
is its ``--help`` text.  ``antishuffle <command>`` (antishuffle/apps/cli.py) and the
services' own ``python -m ecu`` / ``python -m plant_sim`` run theirs through ``execute``,
so that every entry point reports the same errors the same way: a configuration or
``--fault`` error is one line per problem and exit code 2, Ctrl-C is exit code 130, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from types import ModuleType

from antishuffle.errors import USER_ERRORS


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
        return handler(args)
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
    args = command_parser(module, prog).parse_args(argv)
    return execute(module.run, args)
