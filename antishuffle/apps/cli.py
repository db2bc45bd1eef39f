"""The ``antishuffle`` command: one subcommand per job."""

from __future__ import annotations

import argparse
import importlib
import sys

from antishuffle import __version__
from antishuffle.command import execute


# (subcommand, module with add_arguments(parser) and run(args), one-line help)
SUBCOMMANDS = (
    ("simulate", "antishuffle.apps.simulate", "the paper's experiment offline: plant + ECU core, no bus"),
    ("demo", "antishuffle.apps.demo", "both services over a CAN bus, the paper scenario for every controller"),
    ("ecu", "ecu.main", "run the anti-shuffle ECU process on a bus"),
    ("plant", "antishuffle.apps.plant", "run the plant simulator process on a bus; print its metrics"),
    ("telemetry", "antishuffle.apps.telemetry", "subscribe to the Zenoh telemetry; print or record it"),
    ("record", "antishuffle.apps.record", "record a live bus to a log file (any python-can format)"),
    ("replay", "antishuffle.apps.replay", "feed a log's input frames to the ECU; compare with its recorded frames"),
    ("timing", "antishuffle.apps.timing", "frame timing of a log or a live bus: periods, gaps, counters, latency"),
    ("calib", "antishuffle.apps.calib", "read and change a running ECU's calibration; save, load, diff files"),
    ("bench", "antishuffle.apps.bench.suite", "benchmarks: control step, bus timing, simulation speed, memory"),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="antishuffle", description=__doc__)
    parser.add_argument("--version", action="version", version=f"antishuffle {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module_name, help_text in SUBCOMMANDS:
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=module.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(handler=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return execute(args.handler, args)


if __name__ == "__main__":
    sys.exit(main())
