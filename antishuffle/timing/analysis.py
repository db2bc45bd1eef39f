"""Frame-level timing figures: pure functions on arrays of timestamps and counters.

No file, bus or DBC here (``summary.py`` joins them); times in seconds in, milliseconds out
where a name says ``_ms``.

Definitions (all per message, frames in log order):

* **period** ``T_k = t_{k+1} - t_k`` between consecutive frames of one id.
* **deviation** ``|T_k - T_cycle|`` against the DBC cycle time ``T_cycle``; ``p99_dev_ms`` is
  its 99th percentile (numpy's linear interpolation, as in the ECU's own statistics).
* **gap**: a period longer than ``gap_factor * T_cycle`` (default 1.5: at least one frame
  is missing, or the sender stalled for half a cycle).
* **counter jump**: an alive counter that is not the previous one plus one (modulo the
  counter's range): a lost, repeated or reordered frame.
* **latency** of a trigger: the time from the trigger frame to the first response frame
  after it and before the next trigger; a trigger with no such response is unanswered.
  "After" is in log order when positions are given (a lockstep log stamps trigger and
  response with the same simulated time), else in time.

Damage to the time stamps themselves (a logger that stamps frames from two clocks, or
late; frames logged in another order than they were stamped), reported, never repaired:

* **step back**: a frame stamped earlier than the frame before it in the log;
* **repeated stamp**: a frame stamped exactly like the previous frame of its own id (one
  sender cannot put two frames of one id on the bus at the same instant);
* **negative latency**: a response stamped before its trigger although it follows it in
  the log.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_GAP_FACTOR = 1.5


@dataclass(frozen=True)
class Gap:
    """A period longer than ``gap_factor`` cycles: between the frames at positions
    ``index`` and ``index + 1`` of the message's own frame sequence."""

    index: int
    t_before_s: float
    t_after_s: float

    @property
    def period_ms(self) -> float:
        return (self.t_after_s - self.t_before_s) * 1e3


@dataclass(frozen=True)
class PeriodStats:
    """Period statistics of one message. Period fields are None with fewer than two
    frames; deviation fields and ``gaps`` need a cycle time."""

    count: int
    cycle_ms: float | None
    mean_period_ms: float | None
    std_ms: float | None
    min_period_ms: float | None
    max_period_ms: float | None
    p99_dev_ms: float | None
    max_dev_ms: float | None
    gaps: tuple[Gap, ...]


@dataclass(frozen=True)
class LatencyStats:
    """Trigger-to-response latency over a log. ``p50_ms``/``p99_ms``/``max_ms`` are over the
    answered triggers, None if there are none."""

    triggers: int
    answered: int
    unanswered: int
    p50_ms: float | None
    p99_ms: float | None
    max_ms: float | None


def steps_back(timestamps_s: np.ndarray) -> np.ndarray:
    """Positions ``k`` (>= 1) where ``t_k < t_{k-1}``: the log goes back in time."""
    t = np.asarray(timestamps_s, dtype=float)
    return np.flatnonzero(np.diff(t) < 0.0) + 1


def repeated_stamps(timestamps_s: np.ndarray) -> np.ndarray:
    """Positions ``k`` (>= 1) where ``t_k == t_{k-1}`` (give the frames of one id)."""
    t = np.asarray(timestamps_s, dtype=float)
    return np.flatnonzero(np.diff(t) == 0.0) + 1


def periods_s(timestamps_s: np.ndarray) -> np.ndarray:
    """``T_k = t_{k+1} - t_k``."""
    return np.diff(np.asarray(timestamps_s, dtype=float))


def deviations_ms(timestamps_s: np.ndarray, cycle_ms: float) -> np.ndarray:
    """``|T_k - T_cycle|`` in ms, one per period."""
    return np.abs(periods_s(timestamps_s) * 1e3 - cycle_ms)


def find_gaps(timestamps_s: np.ndarray, cycle_ms: float,
              gap_factor: float = DEFAULT_GAP_FACTOR) -> tuple[Gap, ...]:
    """Every period longer than ``gap_factor * cycle_ms``."""
    t = np.asarray(timestamps_s, dtype=float)
    late = np.flatnonzero(periods_s(t) * 1e3 > gap_factor * cycle_ms)
    return tuple(Gap(int(i), float(t[i]), float(t[i + 1])) for i in late)


def period_stats(timestamps_s: np.ndarray, cycle_ms: float | None = None, *,
                 gap_factor: float = DEFAULT_GAP_FACTOR) -> PeriodStats:
    """Count, mean/std/min/max period, p99 and max deviation from ``cycle_ms`` and gaps."""
    t = np.asarray(timestamps_s, dtype=float)
    cycle = float(cycle_ms) if cycle_ms else None
    if t.size < 2:
        return PeriodStats(int(t.size), cycle, None, None, None, None, None, None, ())
    p_ms = periods_s(t) * 1e3
    dev = np.abs(p_ms - cycle) if cycle else None
    return PeriodStats(
        count=int(t.size),
        cycle_ms=cycle,
        mean_period_ms=float(p_ms.mean()),
        std_ms=float(p_ms.std()),
        min_period_ms=float(p_ms.min()),
        max_period_ms=float(p_ms.max()),
        p99_dev_ms=None if dev is None else float(np.percentile(dev, 99)),
        max_dev_ms=None if dev is None else float(dev.max()),
        gaps=find_gaps(t, cycle, gap_factor) if cycle else (),
    )


def counter_jumps(counters: np.ndarray, modulus: int) -> np.ndarray:
    """Positions ``k`` (>= 1) where ``counters[k] != (counters[k-1] + 1) % modulus``."""
    c = np.asarray(counters, dtype=np.int64)
    if c.size < 2:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero((c[1:] - c[:-1]) % modulus != 1) + 1


def match_responses(trigger_t: np.ndarray, response_t: np.ndarray, *,
                    trigger_pos: np.ndarray | None = None,
                    response_pos: np.ndarray | None = None,
                    max_latency_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For each trigger, the index of its response (-1 if none) and the latency in s
    (NaN if none).

    The response of trigger ``i`` is the first response after it and before trigger
    ``i + 1``, ordered by ``*_pos`` (log positions) when given, else by time; a latency
    above ``max_latency_s`` counts as no response.
    """
    tt = np.asarray(trigger_t, dtype=float)
    rt = np.asarray(response_t, dtype=float)
    if (trigger_pos is None) != (response_pos is None):
        raise ValueError("give both trigger_pos and response_pos, or neither")
    if trigger_pos is None:
        tkey, rkey, side = tt, rt, "left"      # a response at the trigger's time counts
    else:
        tkey = np.asarray(trigger_pos, dtype=float)
        rkey = np.asarray(response_pos, dtype=float)
        side = "right"                         # strictly after the trigger in the log
    if np.any(np.diff(tkey) < 0) or np.any(np.diff(rkey) < 0):
        raise ValueError("triggers and responses must each be in order")
    index = np.searchsorted(rkey, tkey, side=side)
    next_trigger = np.append(tkey[1:], np.inf)
    found = index < rkey.size
    safe = np.minimum(index, max(rkey.size - 1, 0))
    if rkey.size:
        found &= rkey[safe] < next_trigger
    latency = np.full(tt.size, np.nan)
    latency[found] = rt[safe[found]] - tt[found]
    if max_latency_s is not None:
        too_late = found & (latency > max_latency_s)
        found &= ~too_late
        latency[too_late] = np.nan
    return np.where(found, safe, -1), latency


def latency_stats(latency_s: np.ndarray) -> LatencyStats:
    """Percentiles over the answered triggers (non-NaN entries of ``latency_s``)."""
    lat = np.asarray(latency_s, dtype=float)
    answered = lat[~np.isnan(lat)] * 1e3
    if answered.size == 0:
        return LatencyStats(int(lat.size), 0, int(lat.size), None, None, None)
    return LatencyStats(
        triggers=int(lat.size),
        answered=int(answered.size),
        unanswered=int(lat.size - answered.size),
        p50_ms=float(np.percentile(answered, 50)),
        p99_ms=float(np.percentile(answered, 99)),
        max_ms=float(answered.max()),
    )
