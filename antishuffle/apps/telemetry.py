"""``antishuffle telemetry``: print and/or record the telemetry streams (Zenoh, loopback only).

Subscribes to KEY (default antishuffle/**) through a Zenoh config (default
config/zenoh/client-connect.json5: a client of the hub on tcp/127.0.0.1:7447), prints one
line per sample and/or writes each sample to --record FILE: MCAP (``.mcap``, JSON Schemas
from the telemetry schema) or JSON lines (any other name).  Stops after
--duration S, after --count N samples, or on SIGINT/SIGTERM, with the recording complete.
Exit status: 0 after a normal end, 2 for a bad config, 1 when no hub answers.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Sequence
from pathlib import Path

from antishuffle.command import run_cli
from antishuffle.telemetry.mcap_recorder import McapRecorder
from antishuffle.telemetry.schema import DEFAULT_KEY_PREFIX
from antishuffle.telemetry.session import (
    TelemetryConfigError,
    TelemetryConnectError,
    open_session,
    shipped_config,
)
from antishuffle.shutdown import stop_on_signals
from antishuffle.telemetry.subscriber import (
    JsonLinesRecorder,
    SamplePrinter,
    SampleQueue,
    receive_loop,
    subscribe,
)

DEFAULT_CONFIG_NAME = "client-connect.json5"
DEFAULT_KEY = f"{DEFAULT_KEY_PREFIX}/**"


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the telemetry options to ``parser`` (a top-level parser or a subparser).

    Under the main CLI: ``add_arguments(sub.add_parser("telemetry"))`` then
    ``set_defaults(handler=run)``; standalone: ``python -m antishuffle.apps.telemetry``.
    """
    parser.add_argument("--record", metavar="FILE", type=Path, default=None,
                        help="write every sample to FILE (overwritten): MCAP for .mcap (JSON Schemas from the "
                             "telemetry schema; Foxglove, PlotJuggler), else JSON lines")
    parser.add_argument("--config", metavar="FILE", type=Path, default=None,
                        help=f"Zenoh JSON5 config (default: config/zenoh/{DEFAULT_CONFIG_NAME}, "
                             "connects to tcp/127.0.0.1:7447)")
    parser.add_argument("--key", metavar="KEY", default=DEFAULT_KEY,
                        help=f"key expression to subscribe to (default: {DEFAULT_KEY})")
    parser.add_argument("--duration", metavar="S", type=_positive_float, default=None,
                        help="stop after S seconds")
    parser.add_argument("--count", metavar="N", type=_positive_int, default=None,
                        help="stop after N samples")
    parser.add_argument("--quiet", action="store_true",
                        help="do not print samples (useful with --record)")


def run(args: argparse.Namespace) -> int:
    """Run the command with parsed ``args`` (the fields ``add_arguments`` defines)."""
    config_path = args.config if args.config is not None else shipped_config(DEFAULT_CONFIG_NAME)
    samples = SampleQueue()
    received = 0
    recorder = None
    with stop_on_signals() as stop, contextlib.ExitStack() as stack:
        try:
            session = stack.enter_context(open_session(config_path))
        except (TelemetryConfigError, FileNotFoundError) as exc:
            print(f"antishuffle telemetry: bad Zenoh config: {exc}", file=sys.stderr)
            return 2
        except TelemetryConnectError as exc:
            print(f"antishuffle telemetry: {exc}\n(is the ECU or the router running?)", file=sys.stderr)
            return 1
        handlers = []
        if args.record is not None:
            recorder_class = McapRecorder if args.record.suffix.lower() == ".mcap" else JsonLinesRecorder
            try:
                recorder = stack.enter_context(recorder_class(args.record))
            except OSError as exc:
                print(f"antishuffle telemetry: cannot write {args.record}: {exc.strerror or exc}", file=sys.stderr)
                return 2
            handlers.append(recorder)
        if not args.quiet:
            handlers.append(SamplePrinter())
        # Declared last, so undeclared first: no sample arrives while the rest closes.
        subscriber = subscribe(session, args.key, samples)
        stack.callback(subscriber.undeclare)
        try:
            received = receive_loop(samples, handlers, stop=stop,
                                    duration_s=args.duration, count=args.count)
        except BrokenPipeError:  # stdout piped into `head`: a normal way to stop
            pass
    summary = f"antishuffle telemetry: {received} samples received"
    if samples.dropped:
        summary += f", {samples.dropped} dropped (queue full)"
    if args.record is not None and recorder is not None:
        summary += f", recorded to {args.record}"
        if getattr(recorder, "skipped", 0):
            summary += f" ({recorder.skipped} undecodable samples not written)"
    print(summary, file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="antishuffle telemetry",
                                     description="Print and/or record the telemetry streams.")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(run_cli(main))
