"""The ``antishuffle`` command: one subcommand per job."""

from __future__ import annotations

import argparse
import sys

from antishuffle import __version__
from antishuffle.config.loader import ConfigError


def build_parser() -> argparse.ArgumentParser:
    from antishuffle import simulate

    parser = argparse.ArgumentParser(prog="antishuffle", description=__doc__)
    parser.add_argument("--version", action="version", version=f"antishuffle {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="the paper's experiment offline: plant + ECU core, no bus",
                       description="Run plant and ECU core in one process (the ECU sampled at 20 ms with "
                                   "zero-order hold) and print the metrics per road segment.")
    simulate.add_arguments(p)
    p.set_defaults(handler=simulate.run)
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
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
