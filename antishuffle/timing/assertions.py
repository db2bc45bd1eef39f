"""Timing requirements as test assertions, on a log file or on frames captured live.

    from antishuffle.timing import assert_cycle_time, assert_latency, assert_no_gaps, assert_no_stamp_damage

    def test_ecu_timing(bus_log):                       # a path, a FrameLog or [can.Message]
        assert_cycle_time(bus_log, "ASC_TorqueComp", period_ms=20, p99_dev_ms=1.0)
        assert_latency(bus_log, trigger="ESC_WheelSpeedFront", response="ASC_TorqueComp",
                       p99_ms=2.0)
        assert_no_gaps(bus_log, ["ESC_WheelSpeedFront", "ASC_TorqueComp"])
        assert_no_stamp_damage(bus_log)

Each raises ``TimingRequirementError`` (an ``AssertionError``: pytest reports it as a
failed assertion) whose message states the requirement, the measured figure and the
offending frames: log position (``#k``, 0-based), timestamp and id, and the frames between
them. ``skip_s`` leaves out the first seconds of the log (start-up). Frame positions are
those of the whole log, so they can be looked up in the file.
"""

from __future__ import annotations

import numpy as np
from cantools.database.can import Database

from antishuffle.timing.loading import FrameLog, LogLike, as_frame_log
from antishuffle.timing.summary import (
    DEFAULT_RESPONSE,
    DEFAULT_TRIGGER,
    MessageTiming,
    TimingReport,
    analyze,
    id_label,
)

_WORST = 5          # offending periods / triggers shown
_BETWEEN = 6        # frames shown between two offending frames


class TimingRequirementError(AssertionError):
    """A timing requirement is not met; ``report`` is the ``TimingReport`` it was checked on."""

    def __init__(self, text: str, report: TimingReport) -> None:
        super().__init__(text)
        self.report = report


def _frame(whole: FrameLog, position: int) -> str:
    msg = whole.messages[position]
    kind = " error" if msg.is_error_frame else " remote" if msg.is_remote_frame else ""
    return f"#{position} {id_label(msg.arbitration_id, msg.is_extended_id)}{kind} t={msg.timestamp:.6f} s"


def _between(whole: FrameLog, first: int, last: int) -> str:
    inner = list(range(first + 1, last))
    if not inner:
        return "      nothing between them in the log"
    shown = ", ".join(_frame(whole, p) for p in inner[:_BETWEEN])
    more = f", ... {len(inner) - _BETWEEN} more" if len(inner) > _BETWEEN else ""
    return f"      between them: {shown}{more}"


def _message(report: TimingReport, name: str) -> MessageTiming:
    if name not in report.messages:
        present = ", ".join(sorted(report.messages)) or "none"
        raise TimingRequirementError(f"no {name} frames in {report.log.source} "
                                     f"(messages present: {present})", report)
    return report.messages[name]


def assert_cycle_time(log: LogLike, message: str, *, period_ms: float | None = None,
                      p99_dev_ms: float, mean_tol_ms: float | None = None, skip_s: float = 0.0,
                      database: Database | None = None) -> None:
    """``message`` is sent every ``period_ms`` (default: its DBC cycle time): the mean period
    is within ``mean_tol_ms`` (default 1 % of the period) of it and the 99th percentile of
    ``|period - period_ms|`` is at most ``p99_dev_ms``."""
    __tracebackhide__ = True
    whole = as_frame_log(log)
    report = analyze(whole, skip_s=skip_s, database=database, trigger=None, response=None)
    timing = _message(report, message)
    cycle = period_ms if period_ms is not None else timing.stats.cycle_ms
    if cycle is None:
        raise ValueError(f"{message} has no cycle time in the DBC; give period_ms")
    tolerance = mean_tol_ms if mean_tol_ms is not None else 0.01 * cycle
    t = timing.timestamps
    if t.size < 2:
        raise TimingRequirementError(f"{message}: {t.size} frame(s) in {whole.source}, "
                                     "need two for a period", report)
    periods_ms = np.diff(t) * 1e3
    deviation = np.abs(periods_ms - cycle)
    p99 = float(np.percentile(deviation, 99))
    mean = float(periods_ms.mean())
    problems = []
    if abs(mean - cycle) > tolerance:
        problems.append(f"mean period {mean:.3f} ms is {mean - cycle:+.3f} ms off {cycle:g} ms "
                        f"(allowed +-{tolerance:g} ms)")
    if p99 > p99_dev_ms:
        problems.append(f"p99 |period - {cycle:g} ms| = {p99:.3f} ms > {p99_dev_ms:g} ms allowed")
    if not problems:
        return
    lines = [f"{message} ({timing.label}) cycle time requirement failed on {whole.source}:",
             *(f"  {p}" for p in problems),
             f"  {periods_ms.size} periods: mean {mean:.3f} ms, min {periods_ms.min():.3f} ms, "
             f"max {periods_ms.max():.3f} ms"]
    offending = np.flatnonzero(deviation > p99_dev_ms)
    if offending.size:
        lines.append(f"  {offending.size} periods deviate by more than {p99_dev_ms:g} ms; "
                     f"worst {min(_WORST, offending.size)}:")
        for k in offending[np.argsort(-deviation[offending])][:_WORST]:
            a, b = int(timing.positions[k]), int(timing.positions[k + 1])
            lines.append(f"    {_frame(whole, a)} -> {_frame(whole, b)}: period "
                         f"{periods_ms[k]:.3f} ms ({periods_ms[k] - cycle:+.3f} ms)")
            lines.append(_between(whole, a, b))
    raise TimingRequirementError("\n".join(lines), report)


def assert_latency(log: LogLike, *, trigger: str = DEFAULT_TRIGGER, response: str = DEFAULT_RESPONSE,
                   p99_ms: float, p50_ms: float | None = None, max_ms: float | None = None,
                   max_unanswered: int = 0, skip_s: float = 0.0,
                   database: Database | None = None) -> None:
    """Every ``trigger`` frame is answered by a ``response`` frame before the next trigger
    (at most ``max_unanswered`` are not), with p99 latency at most ``p99_ms`` (and p50 and
    max at most ``p50_ms`` / ``max_ms`` when given)."""
    __tracebackhide__ = True
    whole = as_frame_log(log)
    report = analyze(whole, skip_s=skip_s, database=database, trigger=trigger, response=response)
    _message(report, trigger)
    lat = report.latency
    assert lat is not None
    s = lat.stats
    problems = []
    if s.unanswered > max_unanswered:
        problems.append(f"{s.unanswered} of {s.triggers} triggers unanswered (allowed {max_unanswered})")
    for label, value, bound in (("p99", s.p99_ms, p99_ms), ("p50", s.p50_ms, p50_ms), ("max", s.max_ms, max_ms)):
        if bound is not None and value is not None and value > bound:
            problems.append(f"{label} latency {value:.3f} ms > {bound:g} ms allowed")
    if not problems:
        return
    lines = [f"latency {trigger} -> {response} requirement failed on {whole.source}:",
             *(f"  {p}" for p in problems),
             f"  {s.answered} of {s.triggers} triggers answered: p50 {_ms(s.p50_ms)}, "
             f"p99 {_ms(s.p99_ms)}, max {_ms(s.max_ms)}"]
    resp = report.messages.get(response)
    answered = np.flatnonzero(~np.isnan(lat.latency_s))
    bound = max_ms if max_ms is not None else p99_ms
    slow = answered[lat.latency_s[answered] * 1e3 > bound]
    if slow.size and resp is not None:
        lines.append(f"  {slow.size} answers slower than {bound:g} ms; slowest {min(_WORST, slow.size)}:")
        for i in slow[np.argsort(-lat.latency_s[slow])][:_WORST]:
            a = int(lat.trigger_positions[i])
            later = resp.positions[resp.positions > lat.trigger_positions[i]]
            b = int(later[0])
            lines.append(f"    {_frame(whole, a)} -> {_frame(whole, b)}: {lat.latency_s[i] * 1e3:.3f} ms")
            lines.append(_between(whole, a, b))
    missing = np.flatnonzero(np.isnan(lat.latency_s))
    if missing.size:
        lines.append(f"  unanswered triggers (first {min(_WORST, missing.size)} of {missing.size}):")
        for i in missing[:_WORST]:
            a = int(lat.trigger_positions[i])
            nxt = (int(lat.trigger_positions[i + 1]) if i + 1 < lat.trigger_positions.size
                   else len(whole))
            lines.append(f"    {_frame(whole, a)}, no {response} before "
                         + (_frame(whole, nxt) if nxt < len(whole) else "the end of the log"))
            lines.append(_between(whole, a, nxt))
    raise TimingRequirementError("\n".join(lines), report)


def assert_no_gaps(log: LogLike, messages: str | list[str] | None = None, *,
                   gap_factor: float = 1.5, check_counters: bool = True, skip_s: float = 0.0,
                   database: Database | None = None) -> None:
    """No period of ``messages`` (default: every DBC message in the log that has a cycle
    time) is longer than ``gap_factor`` cycle times, and (``check_counters``) no alive
    counter jumps. A message named but absent from the log fails."""
    __tracebackhide__ = True
    whole = as_frame_log(log)
    report = analyze(whole, skip_s=skip_s, database=database, trigger=None, response=None, gap_factor=gap_factor)
    if messages is None:
        names = [name for name, m in report.messages.items() if m.known and m.stats.cycle_ms]
    else:
        names = [messages] if isinstance(messages, str) else list(messages)
    lines = []
    for name in names:
        timing = _message(report, name)
        if timing.stats.cycle_ms is None:
            raise ValueError(f"{name} has no cycle time in the DBC: gaps are undefined")
        gaps = timing.stats.gaps
        jumps = timing.counter_jump_positions if check_counters else np.zeros(0, dtype=np.int64)
        if not gaps and not jumps.size:
            continue
        lines.append(f"  {name} ({timing.label}), cycle {timing.stats.cycle_ms:g} ms: "
                     f"{len(gaps)} gaps > {gap_factor:g} cycles, {jumps.size} counter jumps")
        for gap in gaps[:_WORST]:
            a = int(timing.positions[gap.index])
            b = int(timing.positions[gap.index + 1])
            lines.append(f"    gap {_frame(whole, a)} -> {_frame(whole, b)}: {gap.period_ms:.3f} ms")
            lines.append(_between(whole, a, b))
        for position in jumps[:_WORST]:
            before = timing.positions[timing.positions < position]
            p = int(position)
            prev = f" after {_frame(whole, int(before[-1]))}" if before.size else ""
            lines.append(f"    counter jump at {_frame(whole, p)}"
                         f" (counter {bytes(whole.messages[p].data)[1] & 0x0F}){prev}")
    if lines:
        raise TimingRequirementError(f"gaps on {whole.source}:\n" + "\n".join(lines), report)


def assert_no_stamp_damage(log: LogLike, *, trigger: str = DEFAULT_TRIGGER, response: str = DEFAULT_RESPONSE,
                           skip_s: float = 0.0, database: Database | None = None) -> None:
    """The log's time stamps are usable: they never go back, no id has two frames with one
    stamp, and no ``response`` is stamped before its ``trigger`` (a logger that stamps from
    two clocks, or stamps sent frames late, fails here)."""
    __tracebackhide__ = True
    whole = as_frame_log(log)
    report = analyze(whole, skip_s=skip_s, database=database, trigger=trigger, response=response)
    found = [d for d in report.damage if d.kind != "file"]
    if found:
        raise TimingRequirementError(f"time stamps of {whole.source} are damaged:\n"
                                     + "\n".join(f"  {d.text}" for d in found), report)


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f} ms"
