"""``antishuffle timing``: frame timing of a log file or of a live bus.

Per message id (named from the DBC where known): count, mean period, std, min/max, p99
deviation from the DBC cycle time, gaps over 1.5 cycles, alive-counter jumps and E2E CRC
failures; and the latency from a trigger to its response (default ESC_WheelSpeedFront ->
ASC_TorqueComp). Tables on screen; ``--json`` and ``--histogram`` on request.

Damage is reported, once each, in the table and the JSON: a part of the file that could
not be read (what was read before is still analysed), time stamps that go back, frames of
one id with the same stamp, answers stamped before their trigger.

Exit status: 0, 1 if the log is damaged, 2 for a usage error, a file without CAN frames or
a live capture that saw none (is the plant or the ECU running, on that interface and channel?).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import can
import numpy as np

from antishuffle.bus import load_database, load_user_database, open_bus
from antishuffle.bus.interfaces import bus_kwargs
from antishuffle.errors import UnusableFileError
from antishuffle.outputs import check_outputs
from antishuffle.shutdown import stop_on_signals
from antishuffle.timing.loading import FrameLog, LogReadError, capture, load_log, require_frames
from antishuffle.timing.summary import DEFAULT_RESPONSE, DEFAULT_TRIGGER, TimingReport, analyze


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", type=Path,
                        help="log file (.blf .asc .log .trc .csv .db .mf4, optionally .gz)")
    live = parser.add_argument_group("live bus (instead of FILE)")
    live.add_argument("--interface", choices=("socketcan", "udp_multicast", "virtual"))
    live.add_argument("--channel", help="vcan0, an IPv4 multicast group, a virtual channel name")
    live.add_argument("--duration", type=float, metavar="S", help="capture this long (s)")
    live.add_argument("--save", type=Path, metavar="LOG", help="also write the captured frames to LOG")
    parser.add_argument("--dbc", type=Path, help="DBC naming ids, cycle times and E2E (default: the project's)")
    parser.add_argument("--trigger", default=DEFAULT_TRIGGER, help=f"latency trigger message (default {DEFAULT_TRIGGER})")
    parser.add_argument("--response", default=DEFAULT_RESPONSE, help=f"latency response message (default {DEFAULT_RESPONSE})")
    parser.add_argument("--no-latency", action="store_true", help="skip the trigger -> response latency")
    parser.add_argument("--gap-factor", type=float, default=1.5, help="a gap is a period over this many cycles")
    parser.add_argument("--skip-s", type=float, default=0.0, metavar="S",
                        help="leave out the first S seconds (start-up); positions stay those of the file")
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures as JSON")
    parser.add_argument("--histogram", type=Path, metavar="PNG", help="write period and latency histograms")


def run(args: argparse.Namespace) -> int:
    if (args.file is None) == (args.interface is None):
        print("error: give a log FILE or --interface/--channel/--duration", file=sys.stderr)
        return 2
    check_outputs({"FILE": args.file, "--dbc": args.dbc},
                  {"--save": args.save, "--json": args.json, "--histogram": args.histogram})
    if args.histogram:
        _check_histogram_format(args.histogram)
    database = load_database() if args.dbc is None else load_user_database(args.dbc)
    if args.skip_s < 0.0:
        print("error: --skip-s must be >= 0", file=sys.stderr)
        return 2
    file_damage = None
    if args.file is not None:
        try:
            frames = load_log(args.file)
        except LogReadError as exc:
            frames, file_damage = exc.partial, exc
        except (FileNotFoundError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        if file_damage is None:      # a damaged file's report says what was read, and exits 1
            require_frames(frames, args.file)
    else:
        if args.duration is None:
            print("error: a live capture needs --duration S", file=sys.stderr)
            return 2
        frames, nothing = _capture(args)
        if nothing is not None:             # a zero-frame table would pass for a timing
            print(f"error: {nothing}", file=sys.stderr)
            return 2
    trigger, response = (None, None) if args.no_latency else (args.trigger, args.response)
    try:
        report = analyze(frames, database=database, trigger=trigger, response=response,
                         gap_factor=args.gap_factor, skip_s=args.skip_s, file_damage=file_damage)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(report.format_tables())
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report.to_json(), indent=2) + "\n")
    if args.histogram:
        write_histogram(report, args.histogram)
        print(f"histogram {args.histogram}")
    if report.damage:
        kinds = ", ".join(d.kind for d in report.damage)
        print(f"error: {report.log.source} is damaged ({kinds}; listed above)", file=sys.stderr)
        return 1
    return 0


def _capture(args: argparse.Namespace) -> tuple[FrameLog, str | None]:
    """The frames on the bus of ``--interface``/``--channel`` for ``--duration`` s (less
    after a signal), and why there are none (None if there are)."""
    cfg = {"interface": args.interface}
    if args.channel:
        cfg["channel"] = args.channel
    where = f"{args.interface}:{bus_kwargs(cfg)['channel']}"
    with stop_on_signals() as stop, contextlib.ExitStack() as stack:
        bus = open_bus(cfg, receive_fd=True)   # every frame on the bus, CAN FD ones too
        stack.callback(bus.shutdown)
        print(f"timing: capturing {where} for {args.duration:g} s", file=sys.stderr, flush=True)
        started_s = time.monotonic()
        frames = capture(bus, duration_s=args.duration, stop=stop)
        listened_s = time.monotonic() - started_s
        if len(frames) and args.save:       # a signal while it is written waits for its end
            _save(frames, args.save)
    if len(frames):
        return frames, None
    stopped = f" (stopped by {stop.signal.name})" if stop.signal is not None else ""
    return frames, (f"no frames seen on {where} in {listened_s:.1f} s{stopped}: is the plant or the ECU "
                    "running, on this interface and channel?")


def _save(frames: FrameLog, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with can.Logger(str(path)) as writer:
        for msg in frames:
            writer.on_message_received(msg)


def _check_histogram_format(path: Path) -> None:
    """Before the analysis: matplotlib takes the image format from the extension, and would
    fail only when it saves."""
    # matplotlib (0.3-0.6 s of imports) only for --histogram
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix.lower().lstrip(".") not in formats:
        raise UnusableFileError(f"--histogram {path}: no image format '{path.suffix or 'no extension'}'; "
                                f"use one of {', '.join('.' + f for f in sorted(formats))}")


def write_histogram(report: TimingReport, path: Path) -> None:
    """Signed period deviation (period - cycle) per message with a cycle time, and the
    trigger -> response latency; one panel each, counts on a log scale."""
    # matplotlib (0.3-0.6 s of imports) only for --histogram
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    timed = [m for m in report.messages.values() if m.stats.cycle_ms and m.timestamps.size > 1]
    latency = report.latency
    has_latency = latency is not None and latency.stats.answered > 0
    panels = len(timed) + has_latency
    fig = Figure(figsize=(7.0, 1.9 * max(panels, 1) + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(max(panels, 1), 1, squeeze=False)[:, 0]
    for ax, m in zip(axes, timed):
        deviation = np.diff(m.timestamps) * 1e3 - m.stats.cycle_ms
        ax.hist(deviation, bins=80, color="tab:blue")
        ax.set_yscale("log")
        ax.axvline(0.0, color="0.5", lw=0.8)
        ax.set_title(f"{m.name} ({m.label}): period - {m.stats.cycle_ms:g} ms, "
                     f"p99 |dev| {m.stats.p99_dev_ms:.3f} ms", fontsize=9)
        ax.set_xlabel("ms", fontsize=8)
    if has_latency:
        ax = axes[len(timed)]
        values = latency.latency_s[~np.isnan(latency.latency_s)] * 1e3
        ax.hist(values, bins=80, color="tab:green")
        ax.set_yscale("log")
        ax.set_title(f"latency {latency.trigger} -> {latency.response}: p50 {latency.stats.p50_ms:.3f} ms, "
                     f"p99 {latency.stats.p99_ms:.3f} ms, {latency.stats.unanswered} unanswered", fontsize=9)
        ax.set_xlabel("ms", fontsize=8)
    if panels == 0:
        axes[0].text(0.5, 0.5, "no periodic frames", ha="center", va="center")
    fig.suptitle(Path(report.log.source).name, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
