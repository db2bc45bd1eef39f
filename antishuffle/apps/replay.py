"""``antishuffle replay``: a logger's file into the ECU, and process-replay regression.

The recorded input frames (the DBC messages the ECU receives: EMS_EngineData,
ESC_WheelSpeedFront, ESC_WheelSpeedRear, good or bad) are fed, in timestamp order (file
order among equal times), to the live service's own loop, ``ecu.service.EcuService``, over
a bus object that serves them and collects what the ECU sends: the ECU logic is the same
code as on a real bus, one cycle per ESC_WheelSpeedFront trigger.

* ``--fast`` (default): as fast as the ECU computes, on the service's ``frames`` time base
  (one period per trigger, as in a lockstep run): deterministic. The ECU's frames are
  stamped with the time of the input frame that triggered them.
* ``--realtime``: at the recorded pace, on the ``monotonic`` time base of a live ECU (its
  own deadline runs a cycle when a trigger is late or missing, as live).

Outputs: ``--out LOG`` (any python-can format: the input frames fed plus the ECU's frames,
so the result replays and compares like the original; ``--outputs-only`` for the ECU's
alone), ``--json`` / ``--csv`` (the ECU's frames decoded, and per cycle the ECU's internal
figures). The last ASC_TorqueComp (Mode OFF) that the ECU sends when it stops is marked
``final``.

Process replay (openpilot's model): when the file also holds the ECU's own frames
(ASC_TorqueComp, ASC_Status), the k-th recorded frame of each is compared with the k-th
replayed one, signal by signal: scaled signals within one LSB of their DBC scaling, integer
signals (modes, flags, counters) exactly; the CRC follows from the others and is not
compared, nor (unless ``--strict-timing``) the overrun flag and count, which depend on the
wall-clock time a cycle took, not on the inputs. The frames the ECU sent in the last cycle
and its final frame may be missing from the recording (the logger stopped before they
arrived). On any difference the first divergence and a summary are printed.

What replays exactly: a lockstep log (``antishuffle demo``, ``crossprocess --pacing
lockstep``, the golden log tests/data/golden-alqt.blf), the ECU's own log or the plant's.
A realtime log diverges as soon as the live ECU ran a cycle on its deadline (no input yet
at start-up, a trigger later than period + margin): the replay has no such cycle, and the
alive counters shift. Replaying it still shows what this ECU computes on those inputs.

A signal (SIGINT, SIGTERM, SIGHUP, SIGQUIT) ends the replay after the cycle under way; the
outputs are written from what was replayed, not compared, and said to be partial (exit
status 128 + the signal).

Exit status: 0 (a match, or nothing to compare), 1 (a difference), 2 (usage error, a file
that cannot be read to its end, or one with no cycle to replay: no CAN frames, none of the
ECU's inputs, or no ESC_WheelSpeedFront trigger).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
from cantools.database.can import Database

from antishuffle.bus import FaultFlag, load_database
from antishuffle.bus.contract import ECU_NODE, STATUS_MESSAGE, TRIGGER_MESSAGE
from antishuffle.bus.dbc import messages_received_by, messages_sent_by
from antishuffle.bus.e2e import CRC_SIGNAL
from antishuffle.errors import UnusableFileError
from antishuffle.outputs import check_outputs
from antishuffle.resources import config_file
from antishuffle.service_support import log_path_argument
from antishuffle.shutdown import StopFlag, stop_on_signals
from antishuffle.telemetry.sink import RecordingSink
from antishuffle.timing.loading import FrameLog, LogReadError, load_log, require_frames
from ecu.config import load_ecu_settings
from ecu.controller import available_modes
from ecu.service import EcuService
from ecu.service_config import ecu_config_file, load_ecu_service_config



@dataclass
class SentFrame:
    """A frame the ECU sent during the replay: ``cycle`` is the number of trigger frames
    fed before it (1 for the answer to the first trigger)."""

    message: can.Message
    cycle: int
    final: bool = False


class ReplayBus:
    """Serves recorded frames to ``EcuService.run`` (its ``recv``) and keeps what the ECU
    sends (its ``send``); sets ``stop`` once every frame has been served.

    ``realtime`` serves each frame at its recorded offset from ``start_s`` (default: the
    first frame's time), on the monotonic clock; otherwise at once.
    """

    def __init__(self, frames: list[can.Message], trigger_id: int, stop: threading.Event, *,
                 realtime: bool, start_s: float | None = None) -> None:
        self._frames = frames
        self._next = 0
        self._trigger_id = trigger_id
        self._stop = stop
        self._realtime = realtime
        self._t0_log = start_s if start_s is not None else (frames[0].timestamp if frames else 0.0)
        self._t0_wall: float | None = None
        self._now_log = self._t0_log
        self.triggers_fed = 0
        self.sent: list[SentFrame] = []
        self.channel_info = "replay"

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._next >= len(self._frames):
            self._stop.set()
            if self._realtime and timeout:
                time.sleep(min(timeout, 0.001))
            return None
        msg = self._frames[self._next]
        if self._realtime:
            if self._t0_wall is None:
                self._t0_wall = time.monotonic()
            wait = self._t0_wall + (msg.timestamp - self._t0_log) - time.monotonic()
            if wait > 0.0:
                if timeout is not None and wait > timeout:
                    time.sleep(timeout)
                    return None
                time.sleep(wait)
        self._next += 1
        self._now_log = msg.timestamp
        if msg.arbitration_id == self._trigger_id and not msg.is_extended_id:
            self.triggers_fed += 1
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._realtime and self._t0_wall is not None:
            msg.timestamp = self._t0_log + (time.monotonic() - self._t0_wall)
        else:
            msg.timestamp = self._now_log
        msg.is_rx = False
        self.sent.append(SentFrame(msg, self.triggers_fed, final=self._stop.is_set()))

    @property
    def served(self) -> int:
        """How many of the frames have been handed to the ECU."""
        return self._next

    def shutdown(self) -> None:
        pass


@dataclass
class ReplayResult:
    inputs: list[can.Message]
    sent: list[SentFrame]
    telemetry: list[dict]
    cycles: int
    triggers: int
    recorded_outputs: dict[str, list[can.Message]] = field(default_factory=dict)
    stopped_by: signal.Signals | None = None
    """The signal that ended the replay early: ``inputs`` are then the frames fed so far,
    and ``unfed`` counts the rest."""
    unfed: int = 0


def input_frames(log: Iterable[can.Message], database: Database) -> list[can.Message]:
    """The frames the ECU would receive, in timestamp order (stable: file order among equal
    times): data frames of the DBC messages the ASC node receives."""
    ids = {(m.frame_id, bool(m.is_extended_frame)) for m in messages_received_by(database, ECU_NODE)}
    frames = [m for m in log if not (m.is_error_frame or m.is_remote_frame)
              and (m.arbitration_id, bool(m.is_extended_id)) in ids]
    order = np.argsort(np.array([m.timestamp for m in frames]), kind="stable")
    return [frames[i] for i in order]


def require_cycles(log: FrameLog, path: Path) -> None:
    """``UnusableFileError`` unless ``log`` has the ECU's input frames and a trigger among them:
    without them no cycle runs (in --fast; in --realtime only deadline cycles on no input),
    and a replay would compare nothing and report it as a success."""
    database = load_database()
    frames = input_frames(log, database)
    names = ", ".join(m.name for m in messages_received_by(database, ECU_NODE))
    if not frames:
        raise UnusableFileError(f"no ECU input frames in {path}: none of its {len(log)} frames is one the ECU "
                                f"receives ({names}); replay a log of the ECU's bus")
    trigger_id = database.get_message_by_name(TRIGGER_MESSAGE).frame_id
    if not any(m.arbitration_id == trigger_id and not m.is_extended_id for m in frames):
        raise UnusableFileError(f"no ECU cycle to replay in {path}: {len(frames)} input frames but no "
                                f"{TRIGGER_MESSAGE}, the frame that starts a cycle; nothing replayed")


def recorded_outputs(log: Iterable[can.Message], database: Database) -> dict[str, list[can.Message]]:
    """The ECU's own frames in the file, by message name, in file order."""
    by_id = {(m.frame_id, bool(m.is_extended_frame)): m.name for m in messages_sent_by(database, ECU_NODE)}
    out: dict[str, list[can.Message]] = {name: [] for name in by_id.values()}
    for msg in log:
        name = by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if name is not None and not (msg.is_error_frame or msg.is_remote_frame):
            out[name].append(msg)
    return out


def replay(log: FrameLog | Iterable[can.Message], *, controller: str = "alqt", realtime: bool = False,
           listen_only: bool = False, service_config: Path | None = None,
           stop: StopFlag | None = None) -> ReplayResult:
    """Run the ECU service over the input frames of ``log``; see the module doc.  ``stop``
    (from ``stop_on_signals``), when a signal sets it, ends the replay after the cycle under
    way: the result holds what was fed and sent so far."""
    database = load_database()
    messages = list(log)
    path = service_config or config_file("services", "ecu-virtual.toml")
    cfg = load_ecu_service_config(path)
    settings = load_ecu_settings(ecu_config_file(path, cfg))
    if controller not in available_modes(settings):
        raise ValueError(f"unknown controller '{controller}' (known: {', '.join(available_modes(settings))})")
    task = cfg.task.model_copy(update={"trigger": "frame",
                                       "time_base": "monotonic" if realtime else "frames"})
    frames = input_frames(messages, database)
    stop = stop if stop is not None else StopFlag()
    trigger_id = database.get_message_by_name(TRIGGER_MESSAGE).frame_id
    # realtime: from the file's first frame of any kind, so that a live ECU's cycles
    # before its first input (recorded in its own log) have their time here too
    start_s = min((m.timestamp for m in messages), default=None)
    bus = ReplayBus(frames, trigger_id, stop, realtime=realtime, start_s=start_s)
    sink = RecordingSink()
    # the live ECU's configuration (ecu/main.py), less what a replay cannot have: injected
    # faults and online calibration
    extra = {}
    if getattr(cfg, "plausibility", None) is not None:
        extra["plausibility"] = cfg.plausibility.limits()
    service = EcuService(settings=settings, task=task, mode=controller, bus=bus, telemetry=sink,
                         listen_only=listen_only, **extra)
    stats = service.run(stop)
    return ReplayResult(inputs=frames[:bus.served], sent=bus.sent, telemetry=sink.telemetry, cycles=stats.cycles,
                        triggers=bus.triggers_fed, recorded_outputs=recorded_outputs(messages, database),
                        stopped_by=stop.signal, unfed=len(frames) - bus.served)


# -- comparison ------------------------------------------------------------------------------

def signal_tolerances(database: Database, message_name: str) -> dict[str, float]:
    """Per signal the allowed difference: one LSB (``|scale|``) for a scaled signal, 0 for
    an integer-coded one (scale 1, offset 0: modes, flags, counters). The CRC is left out."""
    message = database.get_message_by_name(message_name)
    out = {}
    for signal in message.signals:
        if signal.name == CRC_SIGNAL:
            continue
        integer = float(signal.scale) == 1.0 and float(signal.offset) == 0.0
        out[signal.name] = 0.0 if integer else abs(float(signal.scale))
    return out


TIMING_DEPENDENT_BITS = {(STATUS_MESSAGE, "FaultFlags"): int(FaultFlag.OVERRUN)}
"""Bits that depend on the wall-clock compute time of a cycle, not on the inputs: a replay
cannot reproduce them, and they are masked out unless ``strict_timing``."""
TIMING_DEPENDENT_SIGNALS = {(STATUS_MESSAGE, "OverrunCount")}


def _decode(database: Database, msg: can.Message) -> dict[str, float] | None:
    try:
        return database.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
    except Exception:  # noqa: BLE001 - a frame cantools cannot decode compares as unequal
        return None


@dataclass
class Divergence:
    message: str
    index: int
    recorded_t_s: float | None
    replayed_t_s: float | None
    signal: str
    recorded: float | None
    replayed: float | None
    tolerance: float | None

    def describe(self) -> str:
        if self.signal == "<missing>":
            side = "replay" if self.replayed is None else "recording"
            t = self.recorded_t_s if self.replayed is None else self.replayed_t_s
            return f"{self.message}[{self.index}] (t={t:.6f} s) is missing from the {side}"
        return (f"{self.message}[{self.index}] recorded t={self.recorded_t_s:.6f} s / replayed "
                f"t={self.replayed_t_s:.6f} s: {self.signal} recorded {self.recorded!r}, "
                f"replayed {self.replayed!r} (tolerance {self.tolerance:g})")


def compare(result: ReplayResult, database: Database | None = None, *,
            strict_timing: bool = False) -> dict:
    """The process-replay comparison of ``result`` with the ECU frames recorded in the file
    (see the module doc): ``{"compared", "match", "messages": {...}, "first_divergence"}``.

    The overrun bit of ASC_Status.FaultFlags and ASC_Status.OverrunCount depend on how long
    each cycle took on the wall clock, not on the inputs: they are left out unless
    ``strict_timing``."""
    db = database if database is not None else load_database()
    recorded = result.recorded_outputs
    if not any(recorded.values()):
        return {"compared": False, "match": None, "messages": {}, "first_divergence": None,
                "note": "the file holds no ECU frames to compare"}
    replayed: dict[str, list[SentFrame]] = {name: [] for name in recorded}
    for sent in result.sent:
        name = db.get_message_by_frame_id(sent.message.arbitration_id).name
        replayed.setdefault(name, []).append(sent)
    first: Divergence | None = None
    summary = {}
    for name, rec in recorded.items():
        rep = replayed.get(name, [])
        tolerances = signal_tolerances(db, name)
        if not strict_timing:
            for key in TIMING_DEPENDENT_SIGNALS:
                if key[0] == name:
                    tolerances.pop(key[1], None)
        per_signal = {s: {"max_abs_diff": 0.0, "mismatches": 0, "tolerance": tol} for s, tol in tolerances.items()}
        bad_frames = 0
        divergences: list[Divergence] = []
        for k in range(min(len(rec), len(rep))):
            a, b = _decode(db, rec[k]), _decode(db, rep[k].message)
            frame_bad = False
            for sig, tol in tolerances.items():
                va = None if a is None else a.get(sig)
                vb = None if b is None else b.get(sig)
                mask = 0 if strict_timing else TIMING_DEPENDENT_BITS.get((name, sig), 0)
                if mask and va is not None and vb is not None:
                    va, vb = int(va) & ~mask, int(vb) & ~mask
                if va is None or vb is None:
                    diff = math.inf
                else:
                    diff = abs(float(va) - float(vb))
                    per_signal[sig]["max_abs_diff"] = max(per_signal[sig]["max_abs_diff"], diff)
                if diff > tol + 1e-9 * max(1.0, tol):
                    per_signal[sig]["mismatches"] += 1
                    frame_bad = True
                    divergences.append(Divergence(name, k, rec[k].timestamp, rep[k].message.timestamp,
                                                  sig, va, vb, tol))
            bad_frames += frame_bad
        # the ECU's frames of the last cycle, and its final frame, may be missing from the
        # recording: the logger stopped before they arrived
        extra_replayed = [s for s in rep[len(rec):] if s.cycle < result.triggers and not s.final]
        extra_recorded = rec[len(rep):]
        if extra_replayed:
            s = extra_replayed[0]
            divergences.append(Divergence(name, len(rec), None, s.message.timestamp, "<missing>",
                                          None, 0.0, None))
        if extra_recorded:
            divergences.append(Divergence(name, len(rep), extra_recorded[0].timestamp, None, "<missing>",
                                          0.0, None, None))
        if divergences and (first is None or _earlier(divergences[0], first)):
            first = divergences[0]
        summary[name] = {"recorded": len(rec), "replayed": len(rep), "compared": min(len(rec), len(rep)),
                         "mismatching_frames": bad_frames, "missing_from_recording": len(extra_replayed),
                         "missing_from_replay": len(extra_recorded), "signals": per_signal}
    match = first is None
    return {"compared": True, "match": match, "messages": summary,
            "first_divergence": None if first is None else {**first.__dict__, "text": first.describe()}}


def _earlier(a: Divergence, b: Divergence) -> bool:
    def key(d: Divergence) -> float:
        t = d.recorded_t_s if d.recorded_t_s is not None else d.replayed_t_s
        return math.inf if t is None else t
    return key(a) < key(b)


def format_comparison(comparison: dict) -> str:
    if not comparison["compared"]:
        return f"process replay: {comparison['note']}"
    lines = [f"process replay: {'MATCH' if comparison['match'] else 'MISMATCH'}"]
    for name, m in comparison["messages"].items():
        worst = ", ".join(f"{s} {v['max_abs_diff']:g}/{v['tolerance']:g}" for s, v in m["signals"].items()
                          if v["mismatches"] or v["max_abs_diff"])
        lines.append(f"  {name}: {m['compared']} compared ({m['recorded']} recorded, {m['replayed']} replayed), "
                     f"{m['mismatching_frames']} differ" + (f"; max |diff|/tolerance: {worst}" if worst else ""))
    if comparison["first_divergence"]:
        lines.append(f"  first divergence: {comparison['first_divergence']['text']}")
    return "\n".join(lines)


# -- outputs ---------------------------------------------------------------------------------

def decoded_outputs(result: ReplayResult, database: Database | None = None) -> list[dict]:
    """One row per frame the ECU sent: ``t_s``, ``message``, ``cycle``, ``final`` and the
    signals (raw integer values for the enumerations)."""
    db = database if database is not None else load_database()
    rows = []
    for sent in result.sent:
        message = db.get_message_by_frame_id(sent.message.arbitration_id)
        signals = _decode(db, sent.message) or {}
        rows.append({"t_s": sent.message.timestamp, "message": message.name, "cycle": sent.cycle,
                     "final": sent.final, **{k: v for k, v in signals.items()}})
    return rows


def write_csv(path: Path, rows: list[dict]) -> None:
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def write_log(path: Path, result: ReplayResult, *, outputs_only: bool) -> None:
    frames = [s.message for s in result.sent]
    if not outputs_only:
        # inputs first among equal times: the ECU answers after its trigger
        tagged = [(m.timestamp, 0, i, m) for i, m in enumerate(result.inputs)]
        tagged += [(m.timestamp, 1, i, m) for i, m in enumerate(frames)]
        frames = [m for *_, m in sorted(tagged, key=lambda x: x[:3])]
    path.parent.mkdir(parents=True, exist_ok=True)
    with can.Logger(str(path)) as writer:
        for msg in frames:
            writer.on_message_received(msg)


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


_TELEMETRY_KEYS = ("t_s", "compensation_nm", "mode", "active", "regime", "slope_estimate",
                   "fault_flags", "invalid_inputs")


# -- the command -----------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="a recorded log (.blf .asc .log .trc .csv ...)")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--fast", dest="realtime", action="store_false",
                      help="as fast as possible, frames time base: deterministic (default)")
    pace.add_argument("--realtime", dest="realtime", action="store_true",
                      help="at the recorded pace, the live ECU's monotonic time base")
    parser.set_defaults(realtime=False)
    parser.add_argument("--controller", default="alqt", help="none, flqt-<regime>, alqt (default alqt)")
    parser.add_argument("--config", type=Path, default=None,
                        help="ECU service config for [task] and the tuning (default config/services/ecu-virtual.toml)")
    parser.add_argument("--listen-only", action="store_true", help="shadow mode: compute, send nothing")
    parser.add_argument("--out", type=log_path_argument, metavar="LOG", help="write inputs + the ECU's frames")
    parser.add_argument("--outputs-only", action="store_true", help="--out holds the ECU's frames only")
    parser.add_argument("--json", type=Path, metavar="OUT", help="decoded ECU frames, per-cycle figures, comparison")
    parser.add_argument("--csv", type=Path, metavar="OUT", help="decoded ECU frames, one row per frame")
    parser.add_argument("--no-compare", action="store_true", help="do not compare with the recorded ECU frames")
    parser.add_argument("--strict-timing", action="store_true",
                        help="also compare the overrun flag and count (wall-clock dependent)")


def run(args: argparse.Namespace) -> int:
    check_outputs({"FILE": args.file}, {"--out": args.out, "--csv": args.csv, "--json": args.json})
    try:
        log = load_log(args.file)
    except LogReadError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    require_cycles(require_frames(log, args.file), args.file)
    # a signal ends the replay after its cycle; the outputs then hold the replay so far
    with stop_on_signals() as stop:
        try:
            result = replay(log, controller=args.controller, realtime=args.realtime,
                            listen_only=args.listen_only, service_config=args.config, stop=stop)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return _report(args, result)


def _report(args: argparse.Namespace, result: ReplayResult) -> int:
    """The summary, the comparison and the outputs of ``result``; the exit status."""
    sent = sum(not s.final for s in result.sent)
    print(f"replay {args.file}: {len(result.inputs)} input frames, {result.triggers} triggers, "
          f"{result.cycles} ECU cycles, {sent} frames sent (+{len(result.sent) - sent} final), "
          f"{'realtime' if args.realtime else 'fast'}, controller {args.controller}"
          + (", listen-only" if args.listen_only else ""))
    stopped = result.stopped_by
    if stopped is not None:
        note = f"not compared (stopped by {stopped.name}: a partial replay)"
    elif args.no_compare or args.listen_only:
        note = "not compared (--no-compare or --listen-only)"
    else:
        note = None
    comparison = (compare(result, strict_timing=args.strict_timing) if note is None
                  else {"compared": False, "match": None, "messages": {}, "first_divergence": None, "note": note})
    print(format_comparison(comparison))
    if args.out:
        write_log(args.out, result, outputs_only=args.outputs_only)
        print(f"log {args.out}")
    rows = decoded_outputs(result)
    if args.csv:
        write_csv(args.csv, rows)
        print(f"csv {args.csv}")
    if args.json:
        payload = {"file": str(args.file), "controller": args.controller,
                   "mode": "realtime" if args.realtime else "fast", "listen_only": args.listen_only,
                   "input_frames": len(result.inputs), "triggers": result.triggers, "cycles": result.cycles,
                   "stopped_by": None if stopped is None else stopped.name,
                   "outputs": rows,
                   "cycles_detail": [{k: t.get(k) for k in _TELEMETRY_KEYS} for t in result.telemetry],
                   "comparison": comparison}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_json_safe(payload), indent=2) + "\n")
        print(f"json {args.json}")
    if stopped is not None:
        total = len(result.inputs) + result.unfed
        print(f"error: stopped by {stopped.name} after {len(result.inputs)} of {total} input frames: the "
              f"replay and its outputs are partial (closed, readable)", file=sys.stderr)
        return 128 + stopped
    return 1 if comparison["match"] is False else 0
