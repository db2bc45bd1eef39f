"""The timing report of a log: per message id and for one trigger -> response pair.

``analyze(log)`` groups the data frames by id, names them from the DBC where it knows the
id (else ``0x123``: reported, never fatal), and computes with ``analysis.py``:

* per message: count, mean/std/min/max period, p99 and max deviation from the DBC cycle
  time, gaps over 1.5 cycles, alive-counter jumps, E2E CRC failures and wrong lengths
  (through ``antishuffle.bus.e2e``, for the messages the DBC protects);
* the latency from each trigger (default ``ESC_WheelSpeedFront``, the ECU task's trigger)
  to its response (default ``ASC_TorqueComp``): p50/p99/max and unanswered triggers;
* damage: a part of the file that could not be read (``LogReadError``), time stamps that
  go back, repeated stamps of one id and negative latencies (``analysis.py``), each with
  its count and the log position of the first one.  The figures are still computed on
  the stamps as they are: damage is reported, not repaired.

``skip_s`` leaves out the frames stamped less than ``skip_s`` after the earliest stamp
(start-up); positions stay those of the whole log, so they can be looked up in the file.

Error frames and remote frames are counted, not timed; CAN FD frames are counted and timed
like any data frame (a DBC message sent as FD fails its length check).

``TimingReport.to_json()`` is the JSON of ``antishuffle timing --json``, and
``format_tables()`` what it prints.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from cantools.database.can import Database, Message

from antishuffle.bus import e2e, load_database
from antishuffle.bus.contract import COMPENSATION_MESSAGE, TRIGGER_MESSAGE
from antishuffle.bus.e2e import E2EConfig
from antishuffle.timing.analysis import (
    DEFAULT_GAP_FACTOR,
    LatencyStats,
    PeriodStats,
    counter_jumps,
    latency_stats,
    match_responses,
    period_stats,
    repeated_stamps,
    steps_back,
)
from antishuffle.timing.loading import FrameLog, LogLike, LogReadError, as_frame_log

DEFAULT_TRIGGER = TRIGGER_MESSAGE
DEFAULT_RESPONSE = COMPENSATION_MESSAGE
_MAX_LISTED = 20  # gaps / jumps listed by position in the JSON, per message


def id_label(frame_id: int, is_extended: bool = False) -> str:
    """``0x111`` for an 11-bit id, ``0x18FEF100`` for a 29-bit one."""
    return f"0x{frame_id:08X}" if is_extended else f"0x{frame_id:03X}"


@dataclass
class MessageTiming:
    """The frames of one id and their figures. ``positions`` index the ``FrameLog``;
    ``counter_jump_positions`` and ``bad_crc_positions`` too."""

    name: str
    frame_id: int
    is_extended: bool
    known: bool
    positions: np.ndarray
    timestamps: np.ndarray
    stats: PeriodStats
    counter_modulus: int | None = None
    counter_jump_positions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    bad_crc_positions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    wrong_length_positions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    repeated_stamp_positions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def label(self) -> str:
        return id_label(self.frame_id, self.is_extended)

    def to_json(self) -> dict:
        s = self.stats
        return {
            "id": self.label, "known": self.known, "count": s.count, "cycle_ms": s.cycle_ms,
            "mean_period_ms": s.mean_period_ms, "std_ms": s.std_ms,
            "min_period_ms": s.min_period_ms, "max_period_ms": s.max_period_ms,
            "p99_dev_ms": s.p99_dev_ms, "max_dev_ms": s.max_dev_ms,
            "gaps": len(s.gaps),
            "gap_list": [{"t_before_s": g.t_before_s, "t_after_s": g.t_after_s,
                          "period_ms": g.period_ms} for g in s.gaps[:_MAX_LISTED]],
            "counter_jumps": None if self.counter_modulus is None else int(self.counter_jump_positions.size),
            "crc_errors": None if self.counter_modulus is None else int(self.bad_crc_positions.size),
            "dlc_errors": None if self.counter_modulus is None else int(self.wrong_length_positions.size),
            "repeated_stamps": int(self.repeated_stamp_positions.size),
            "first_t_s": float(self.timestamps[0]) if self.timestamps.size else None,
            "last_t_s": float(self.timestamps[-1]) if self.timestamps.size else None,
        }


@dataclass
class LatencyTiming:
    trigger: str
    response: str
    stats: LatencyStats
    trigger_positions: np.ndarray
    latency_s: np.ndarray
    """Per trigger, NaN if unanswered."""

    @property
    def negative(self) -> np.ndarray:
        """Indices of the triggers whose response is stamped before them."""
        return np.flatnonzero(self.latency_s < 0.0)

    def to_json(self) -> dict:
        s = self.stats
        negative = self.negative
        return {"trigger": self.trigger, "response": self.response, "triggers": s.triggers,
                "answered": s.answered, "unanswered": s.unanswered,
                "p50_ms": s.p50_ms, "p99_ms": s.p99_ms, "max_ms": s.max_ms,
                "min_ms": float(np.nanmin(self.latency_s)) * 1e3 if s.answered else None,
                "negative": int(negative.size)}


@dataclass(frozen=True)
class Damage:
    """Something wrong with the log itself. ``kind``: ``file`` (a part that could not be
    read), ``stamps_out_of_order``, ``repeated_stamps`` or ``negative_latency``; ``count``
    occurrences, the first at log position ``first_position`` (None for ``file``, whose
    ``where`` is a line or byte); ``text`` says it in one line."""

    kind: str
    count: int
    first_position: int | None
    where: str
    text: str

    def to_json(self) -> dict:
        return {"kind": self.kind, "count": self.count, "first_position": self.first_position,
                "where": self.where, "text": self.text}


@dataclass
class TimingReport:
    log: FrameLog
    messages: dict[str, MessageTiming]
    latency: LatencyTiming | None
    error_frames: int
    remote_frames: int
    fd_frames: int
    damage: list[Damage] = field(default_factory=list)
    skip_s: float = 0.0

    @property
    def unknown_ids(self) -> list[str]:
        return [m.label for m in self.messages.values() if not m.known]

    def message(self, name: str) -> MessageTiming:
        try:
            return self.messages[name]
        except KeyError:
            raise KeyError(f"no frames of {name} in {self.log.source}; "
                           f"the log has {sorted(self.messages)}") from None

    def to_json(self) -> dict:
        kept = self.log.timestamps[kept_positions(self.log, self.skip_s)]
        return {
            "file": self.log.source,
            "frames": int(kept.size),
            "skip_s": self.skip_s,
            "duration_s": float(kept.max() - kept.min()) if kept.size else 0.0,
            "error_frames": self.error_frames,
            "remote_frames": self.remote_frames,
            "fd_frames": self.fd_frames,
            "unknown_ids": self.unknown_ids,
            "damage": [d.to_json() for d in self.damage],
            "messages": {name: m.to_json() for name, m in self.messages.items()},
            "latency": None if self.latency is None else self.latency.to_json(),
        }

    def format_tables(self) -> str:
        return format_tables(self.to_json())


def _messages_by_frame(database: Database) -> dict[tuple[int, bool], Message]:
    return {(m.frame_id, bool(m.is_extended_frame)): m for m in database.messages}


def _e2e_configs(database: Database) -> Mapping[str, E2EConfig]:
    """E2E configuration by message name; empty for a DBC without the E2E attributes, and
    without the messages whose layout is not the library's."""
    try:
        table = e2e.e2e_table(database)
    except (KeyError, ValueError):
        return {}
    usable = {}
    for message in database.messages:
        if message.name in table:
            try:
                e2e.check_layout(message)
            except ValueError:
                continue
            usable[message.name] = table[message.name]
    return usable


def resolve_message(database: Database, name_or_id: str | int) -> tuple[str, int, bool]:
    """(name, frame id, extended) of a DBC message given by name, by id (int) or ``"0x111"``."""
    if isinstance(name_or_id, str) and not name_or_id.lower().startswith("0x"):
        try:
            message = database.get_message_by_name(name_or_id)
        except KeyError:
            raise ValueError(f"{name_or_id!r} is not a message of the DBC "
                             f"(known: {', '.join(sorted(m.name for m in database.messages))})") from None
        return message.name, message.frame_id, bool(message.is_extended_frame)
    frame_id = int(name_or_id, 16) if isinstance(name_or_id, str) else int(name_or_id)
    known = _messages_by_frame(database)
    for extended in (False, True):
        if (frame_id, extended) in known:
            return known[(frame_id, extended)].name, frame_id, extended
    return id_label(frame_id), frame_id, frame_id > 0x7FF


def analyze(log: LogLike, *, database: Database | None = None,
            dbc_path: str | os.PathLike[str] | None = None,
            trigger: str | int | None = DEFAULT_TRIGGER, response: str | int | None = DEFAULT_RESPONSE,
            gap_factor: float = DEFAULT_GAP_FACTOR, max_latency_ms: float | None = None,
            skip_s: float = 0.0, file_damage: LogReadError | None = None) -> TimingReport:
    """The timing report of ``log`` (a path, a ``FrameLog`` or a list of ``can.Message``).

    ``database`` (or ``dbc_path``; default the project's DBC) names the ids and gives cycle
    times and E2E parameters. ``trigger``/``response`` None skips the latency. ``skip_s``
    leaves out the start-up (see the module doc); ``file_damage`` is the ``LogReadError``
    of a log that was read only in part (``log`` is then its ``partial``).
    """
    frames = as_frame_log(log)
    db = database if database is not None else load_database(dbc_path)
    known = _messages_by_frame(db)
    e2e_configs = _e2e_configs(db)
    kept = kept_positions(frames, skip_s)

    data_mask = np.zeros(len(frames), dtype=bool)
    error_frames = remote_frames = fd_frames = 0
    for index in kept:
        msg = frames.messages[index]
        if msg.is_error_frame:
            error_frames += 1
        elif msg.is_remote_frame:
            remote_frames += 1
        else:
            data_mask[index] = True
            fd_frames += bool(msg.is_fd)

    messages: dict[str, MessageTiming] = {}
    keys = sorted({(int(i), bool(x)) for i, x in zip(frames.ids[data_mask], frames.extended[data_mask])})
    for frame_id, extended in keys:
        positions = np.flatnonzero(data_mask & (frames.ids == frame_id) & (frames.extended == extended))
        timestamps = frames.timestamps[positions]
        message = known.get((frame_id, extended))
        cycle_ms = float(message.cycle_time) if message is not None and message.cycle_time else None
        timing = MessageTiming(
            name=message.name if message is not None else id_label(frame_id, extended),
            frame_id=frame_id, is_extended=extended, known=message is not None,
            positions=positions, timestamps=timestamps,
            stats=period_stats(timestamps, cycle_ms, gap_factor=gap_factor),
            repeated_stamp_positions=positions[repeated_stamps(timestamps)],
        )
        if message is not None and message.name in e2e_configs:
            _check_e2e(timing, frames, e2e_configs[message.name])
        messages[timing.name] = timing

    latency = None
    if trigger is not None and response is not None:
        trigger_name, _, _ = resolve_message(db, trigger)
        response_name, _, _ = resolve_message(db, response)
        latency = _latency(messages, trigger_name, response_name, max_latency_ms)
    damage = [] if file_damage is None else [Damage("file", 1, None, file_damage.position, str(file_damage))]
    damage += _stamp_damage(frames, kept, messages, latency)
    return TimingReport(log=frames, messages=messages, latency=latency, error_frames=error_frames,
                        remote_frames=remote_frames, fd_frames=fd_frames, damage=damage,
                        skip_s=float(skip_s))


def kept_positions(frames: FrameLog, skip_s: float) -> np.ndarray:
    """Log positions of the frames stamped at least ``skip_s`` after the earliest stamp."""
    if skip_s <= 0.0 or not len(frames):
        return np.arange(len(frames))
    return np.flatnonzero(frames.timestamps >= frames.timestamps.min() + skip_s)


def _stamp_damage(frames: FrameLog, kept: np.ndarray, messages: Mapping[str, MessageTiming],
                  latency: LatencyTiming | None) -> list[Damage]:
    def frame(position: int) -> str:
        msg = frames.messages[position]
        return f"#{position} {id_label(msg.arbitration_id, msg.is_extended_id)} t={msg.timestamp:.6f} s"

    damage = []
    t = frames.timestamps[kept]
    back = steps_back(t)
    if back.size:
        first, before = int(kept[back[0]]), int(kept[back[0] - 1])
        worst_ms = float((t[back - 1] - t[back]).max()) * 1e3
        damage.append(Damage("stamps_out_of_order", int(back.size), first, f"#{first}",
                             f"time stamps go back {back.size} times (first {frame(first)}, "
                             f"{(frames.timestamps[before] - frames.timestamps[first]) * 1e3:.3f} ms before "
                             f"#{before}; worst {worst_ms:.3f} ms)"))
    repeated = [m for m in messages.values() if m.repeated_stamp_positions.size]
    if repeated:
        first = min(int(m.repeated_stamp_positions[0]) for m in repeated)
        total = sum(int(m.repeated_stamp_positions.size) for m in repeated)
        per = ", ".join(f"{m.name} {m.repeated_stamp_positions.size}" for m in repeated)
        damage.append(Damage("repeated_stamps", total, first, f"#{first}",
                             f"{total} frames stamped exactly like the previous frame of their id ({per}; "
                             f"first {frame(first)})"))
    if latency is not None and latency.negative.size:
        negative = latency.negative
        first = int(latency.trigger_positions[negative[0]])
        damage.append(Damage("negative_latency", int(negative.size), first, f"#{first}",
                             f"{negative.size} {latency.response} answers stamped before their "
                             f"{latency.trigger} (first after trigger {frame(first)}: "
                             f"{latency.latency_s[negative[0]] * 1e3:.3f} ms; worst "
                             f"{np.min(latency.latency_s[negative]) * 1e3:.3f} ms)"))
    return damage


def _check_e2e(timing: MessageTiming, frames: FrameLog, config: E2EConfig) -> None:
    good_positions, counters, bad_crc, wrong_length = [], [], [], []
    for position in timing.positions:
        msg = frames.messages[position]
        data = bytes(msg.data)
        if len(data) != config.length_bytes or msg.dlc != len(data):
            wrong_length.append(position)
        elif not e2e.check(data, config):
            bad_crc.append(position)
        else:
            good_positions.append(position)
            counters.append(data[e2e.COUNTER_START_BIT // 8] & ((1 << e2e.COUNTER_LENGTH_BITS) - 1))
    jumps = counter_jumps(np.asarray(counters, dtype=np.int64), config.counter_modulus)
    timing.counter_modulus = config.counter_modulus
    timing.counter_jump_positions = np.asarray(good_positions, dtype=np.int64)[jumps] if jumps.size \
        else np.zeros(0, dtype=np.int64)
    timing.bad_crc_positions = np.asarray(bad_crc, dtype=np.int64)
    timing.wrong_length_positions = np.asarray(wrong_length, dtype=np.int64)


def _latency(messages: Mapping[str, MessageTiming], trigger: str, response: str,
             max_latency_ms: float | None) -> LatencyTiming:
    empty = np.zeros(0)
    trig = messages.get(trigger)
    resp = messages.get(response)
    if trig is None:
        return LatencyTiming(trigger, response, latency_stats(empty), empty.astype(np.int64), empty)
    if resp is None:
        latency = np.full(trig.positions.size, np.nan)
    else:
        _, latency = match_responses(trig.timestamps, resp.timestamps,
                                     trigger_pos=trig.positions, response_pos=resp.positions,
                                     max_latency_s=None if max_latency_ms is None else max_latency_ms / 1e3)
    return LatencyTiming(trigger, response, latency_stats(latency), trig.positions, latency)


def _cell(value, fmt: str = "{:.3f}") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return fmt.format(value) if isinstance(value, float) else str(value)


def format_tables(report: Mapping) -> str:
    """The screen form of ``TimingReport.to_json()``."""
    headers = ["message", "id", "count", "cycle", "mean", "std", "min", "max", "p99 dev", "gaps",
               "ctr jumps", "crc err", "dlc err"]
    rows = []
    for name, m in report["messages"].items():
        rows.append([name, m["id"], str(m["count"]), _cell(m["cycle_ms"], "{:g}"), _cell(m["mean_period_ms"]),
                     _cell(m["std_ms"]), _cell(m["min_period_ms"]), _cell(m["max_period_ms"]),
                     _cell(m["p99_dev_ms"]), str(m["gaps"]) if m["cycle_ms"] else "-",
                     _cell(m["counter_jumps"]), _cell(m["crc_errors"]), _cell(m["dlc_errors"])])
    widths = [max(len(c) for c in column) for column in zip(headers, *rows)]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    skipped = f", the first {report['skip_s']:g} s left out" if report.get("skip_s") else ""
    out = [f"{report['file']}: {report['frames']} frames over {report['duration_s']:.3f} s "
           f"(periods in ms{skipped})", line(headers), "-" * len(line(headers))]
    out += [line(r) for r in rows]
    extras = []
    for key in ("error_frames", "remote_frames", "fd_frames"):
        if report[key]:
            extras.append(f"{report[key]} {key.replace('_', ' ')}")
    if report["unknown_ids"]:
        extras.append(f"ids not in the DBC: {', '.join(report['unknown_ids'])}")
    if extras:
        out.append("; ".join(extras))
    lat = report["latency"]
    if lat is not None:
        if lat["triggers"] == 0:
            out.append(f"latency {lat['trigger']} -> {lat['response']}: no {lat['trigger']} frames")
        else:
            out.append(f"latency {lat['trigger']} -> {lat['response']}: {lat['answered']} of "
                       f"{lat['triggers']} triggers answered, p50 {_cell(lat['p50_ms'])} ms, "
                       f"p99 {_cell(lat['p99_ms'])} ms, max {_cell(lat['max_ms'])} ms, "
                       f"{lat['unanswered']} unanswered")
    for damage in report.get("damage") or ():
        out.append(f"DAMAGED: {damage['text']}")
    return "\n".join(out)
