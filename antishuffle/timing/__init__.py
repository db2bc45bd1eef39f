"""Frame-level timing of CAN logs and live captures: figures, reports and test assertions.

    loading.py     ``load_log(path)`` / ``capture(bus, ...)`` -> ``FrameLog``; damaged files
                   raise ``LogReadError`` naming file and position, with what was read;
                   ``decoded_frames(log, message)``: its signals, E2E-checked
    formats.py     a log whose content is another format than its extension's (a BLF
                   named .asc, a foreign CSV layout), told by its first bytes
    analysis.py    pure functions on timestamp arrays: periods, deviations, gaps, counter
                   jumps, trigger -> response matching, latency percentiles, stamps that
                   go back or repeat
    summary.py     ``analyze(log)`` -> ``TimingReport`` (per DBC message, plus latency),
                   its JSON and its screen tables
    assertions.py  ``assert_cycle_time``, ``assert_latency``, ``assert_no_gaps``,
                   ``assert_no_stamp_damage`` for tests
"""

from antishuffle.timing.analysis import Gap, LatencyStats, PeriodStats
from antishuffle.timing.assertions import (
    TimingRequirementError,
    assert_cycle_time,
    assert_latency,
    assert_no_gaps,
    assert_no_stamp_damage,
)
from antishuffle.timing.loading import FrameLog, LogReadError, as_frame_log, capture, decoded_frames, load_log
from antishuffle.timing.summary import TimingReport, analyze

__all__ = [
    "FrameLog",
    "Gap",
    "LatencyStats",
    "LogReadError",
    "PeriodStats",
    "TimingReport",
    "TimingRequirementError",
    "analyze",
    "as_frame_log",
    "assert_cycle_time",
    "assert_latency",
    "assert_no_gaps",
    "assert_no_stamp_damage",
    "capture",
    "decoded_frames",
    "load_log",
]
