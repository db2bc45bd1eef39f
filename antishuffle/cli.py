"""The ``antishuffle`` command: one subcommand per job."""

from __future__ import annotations

import argparse
import sys

from antishuffle import __version__
from antishuffle.config.loader import ConfigError
from antishuffle.faults import FaultSpecError


def build_parser() -> argparse.ArgumentParser:
    from antishuffle import demo, simulate
    from antishuffle.telemetry import cli as telemetry_cli
    from ecu import main as ecu_main
    from plant_sim import main as plant_main

    parser = argparse.ArgumentParser(prog="antishuffle", description=__doc__)
    parser.add_argument("--version", action="version", version=f"antishuffle {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="the paper's experiment offline: plant + ECU core, no bus",
                       description="Run plant and ECU core in one process (the ECU sampled at 20 ms with "
                                   "zero-order hold) and print the metrics per road segment.")
    simulate.add_arguments(p)
    p.set_defaults(handler=simulate.run)

    p = sub.add_parser("demo", help="both services over a CAN bus, the paper scenario for every controller",
                       description=demo.__doc__)
    demo.add_arguments(p)
    p.set_defaults(handler=demo.run)

    p = sub.add_parser("ecu", help="run the anti-shuffle ECU process on a bus", description=ecu_main.__doc__)
    ecu_main.add_arguments(p)
    p.set_defaults(handler=ecu_main.run)

    p = sub.add_parser("plant", help="run the plant simulator process on a bus", description=plant_main.__doc__)
    plant_main.add_arguments(p)
    p.set_defaults(handler=plant_main.run)

    p = sub.add_parser("telemetry", help="subscribe to the Zenoh telemetry; print or record it",
                       description=telemetry_cli.__doc__)
    telemetry_cli.add_arguments(p)
    p.set_defaults(handler=telemetry_cli.run)

    from antishuffle import bench
    p = sub.add_parser("bench", help="benchmarks: control step, bus timing, simulation speed, memory",
                       description=bench.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    bench.add_arguments(p)
    p.set_defaults(handler=bench.run)

    from antishuffle import calib_cli

    p = sub.add_parser("calib", help="read and change a running ECU's calibration; save, load, diff files",
                       description=calib_cli.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    calib_cli.add_arguments(p)
    p.set_defaults(handler=calib_cli.run)

    from antishuffle import record, replay
    from antishuffle.timing import cli as timing_cli

    p = sub.add_parser("record", help="record a live bus to a log file (any python-can format)",
                       description=record.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    record.add_arguments(p)
    p.set_defaults(handler=record.run)

    p = sub.add_parser("replay", help="feed a log's input frames to the ECU; compare with its recorded frames",
                       description=replay.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    replay.add_arguments(p)
    p.set_defaults(handler=replay.run)

    p = sub.add_parser("timing", help="frame timing of a log or a live bus: periods, gaps, counters, latency",
                       description=timing_cli.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    timing_cli.add_arguments(p)
    p.set_defaults(handler=timing_cli.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from antishuffle.runtime import limit_blas_threads

    args = build_parser().parse_args(argv)
    limit_blas_threads()
    try:
        return args.handler(args)
    except ConfigError as exc:
        print(f"configuration error: {exc}", file=sys.stderr)
        return 2
    except FaultSpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
