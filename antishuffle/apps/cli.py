"""The ``antishuffle`` command: one subcommand per job.

``antishuffle COMMAND --help`` describes each.  ``antishuffle --help`` loads no subcommand:
the table below names each one's module and help line, and only the chosen module is
imported (with the numerics, Zenoh or plotting it needs).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NamedTuple

from antishuffle import __version__
from antishuffle.command import command_parser, execute, run_cli


SERVICES = ("ecu", "plant")   # long-running processes whose start is measured (issue 16: start in seconds)


class Subcommand(NamedTuple):
    name: str
    module: str     # has add_arguments(parser) and run(args); its docstring is the --help text
    help: str


SUBCOMMANDS = (
    Subcommand("simulate", "antishuffle.apps.simulate", "the paper's experiment offline: plant + ECU core, no bus"),
    Subcommand("demo", "antishuffle.apps.demo",
               "both services over a CAN bus, the paper scenario for every controller"),
    Subcommand("ecu", "ecu.main", "run the anti-shuffle ECU process on a bus"),
    Subcommand("plant", "antishuffle.apps.plant", "run the plant simulator process on a bus; print its metrics"),
    Subcommand("telemetry", "antishuffle.apps.telemetry",
               "subscribe to the Zenoh telemetry; print or record it (JSON lines, MCAP)"),
    Subcommand("view", "antishuffle.apps.view", "show the telemetry live in a browser (rerun's web viewer, on 127.0.0.1)"),
    Subcommand("record", "antishuffle.apps.record", "record a live bus to a log file (any python-can format)"),
    Subcommand("replay", "antishuffle.apps.replay",
               "feed a log's input frames to the ECU; compare with its recorded frames"),
    Subcommand("timing", "antishuffle.apps.timing",
               "frame timing of a log or a live bus: periods, gaps, counters, latency"),
    Subcommand("calib", "antishuffle.apps.calib",
               "read and change a running ECU's calibration; save, load, diff files"),
    Subcommand("bench", "antishuffle.apps.bench.suite",
               "benchmarks: control step, bus timing, simulation speed, memory, start-up"),
    Subcommand("convert", "antishuffle.apps.convert",
               "convert a bus log between BLF, ASC, candump, TRC, CSV and MF4 (DBC embedded)"),
    Subcommand("a2l", "antishuffle.apps.a2l", "write the ECU's A2L file for a calibration tool (XCP on UDP and CAN)"),
    Subcommand("warmup", "antishuffle.apps.warmup",
               "compile the numba kernels into their cache (install time; make does it)"),
    Subcommand("batch", "antishuffle.apps.batch",
               "ECU configurations x controllers x scenarios/suites x seeds on the Dask engine"),
    Subcommand("tune", "antishuffle.apps.tune", "search the ECU's tuning on a scenario suite (Optuna on Dask)"),
    Subcommand("suite", "antishuffle.apps.suites", "generate, check or summarize a scenario suite"),
)
_BY_NAME = {command.name: command for command in SUBCOMMANDS}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser: ``--version`` and the list of subcommands, none of them loaded."""
    parser = argparse.ArgumentParser(prog="antishuffle", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"antishuffle {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in SUBCOMMANDS:
        sub.add_parser(command.name, help=command.help, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv_from_process = argv is None   # the console script; a caller's argv is an in-process run
    return run_cli(_dispatch, list(sys.argv[1:] if argv is None else argv), argv_from_process)


def _dispatch(argv: list[str], argv_from_process: bool) -> int:
    command = _BY_NAME.get(argv[0]) if argv else None
    if command is None:  # --help, --version, nothing, or an unknown command: argparse answers and exits
        parser = build_parser()
        parser.parse_args(argv)
        parser.print_usage(sys.stderr)  # reached only for oddities such as "-- simulate"
        return 2
    if argv_from_process and command.name in SERVICES:
        # here, not at the top: ``antishuffle --help`` loads nothing but this module
        from antishuffle import deferred_mf4
        deferred_mf4.defer()   # a service's process: asammdf only when an MF4 is asked for
    module = importlib.import_module(command.module)  # the one lazy import: the chosen subcommand
    args = command_parser(module, f"antishuffle {command.name}").parse_args(argv[1:])
    return execute(module.run, args)


if __name__ == "__main__":
    sys.exit(main())
