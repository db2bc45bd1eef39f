"""Where a service's cycle goes: the duration of each stage, in fixed memory.

The loop writes the clock into ``marks`` at each stage boundary (one list store, ~0.1 us)
and calls ``fold()`` once the cycle's work is done, off the critical path: stage ``i`` is
``marks[i + 1] - marks[i]``.  A stage that did not run in a cycle (the status frame goes
out every fifth cycle; no frame was decoded in a timer cycle) keeps the mark of the stage
before it, lasts 0 ns and is not counted, so each stage's percentiles are over the cycles
that ran it.

Besides the stages, each cycle's wall time (the first working stage's start to the last
mark: ``waiting`` stages before it, e.g. the wait for the frame, are not the cycle's work)
and the CPU time its thread got meanwhile (``time.thread_time_ns``: the kernel's accounting, which leaves out time the
thread was preempted, interrupted or its virtual CPU stalled) are kept, with the slowest
``keep_worst`` cycles and their breakdown: a slow cycle whose CPU time is small waited for
the machine, not for its own work (``t_s``: when it started, on the clock of the marks).
"""

from __future__ import annotations

import heapq
import time

from antishuffle.histogram import LogHistogram


class CycleStages:
    def __init__(self, names: tuple[str, ...], keep_worst: int = 5, waiting: tuple[str, ...] = ()) -> None:
        if tuple(names[:len(waiting)]) != tuple(waiting):
            raise ValueError(f"the waiting stages {waiting} must come first in {names}")
        self.names = names
        self._first_work = len(waiting)
        self.marks = [0] * (len(names) + 1)
        self.cpu_start_ns = 0
        self.stage_us = {name: LogHistogram() for name in names}
        self.cycle_us = LogHistogram()
        self.cpu_us = LogHistogram()
        self._hists = [self.stage_us[name] for name in names]
        self._keep = keep_worst
        self._worst: list[tuple[float, int, dict]] = []   # min-heap of (wall us, seq, detail)
        self._seq = 0

    def start(self, t_ns: int, cpu_ns: int | None = None) -> None:
        """The cycle began at ``t_ns`` (every mark is set to it), its thread's CPU clock
        (``time.thread_time_ns``) read then was ``cpu_ns`` (None: read it now)."""
        marks = self.marks
        for i in range(len(marks)):
            marks[i] = t_ns
        self.cpu_start_ns = time.thread_time_ns() if cpu_ns is None else cpu_ns

    def fold(self) -> None:
        """Add this cycle's stages, wall and CPU time; call after its last mark."""
        cpu_us = (time.thread_time_ns() - self.cpu_start_ns) / 1e3
        marks = self.marks
        # a mark left behind (stage skipped) takes the time of the last mark before it
        for i in range(1, len(marks)):
            if marks[i] < marks[i - 1]:
                marks[i] = marks[i - 1]
        wall_us = (marks[-1] - marks[self._first_work]) / 1e3
        self.cycle_us.add(wall_us)
        self.cpu_us.add(cpu_us)
        durations = []
        for i, hist in enumerate(self._hists):
            d = marks[i + 1] - marks[i]
            if d > 0:
                hist.add(d / 1e3)
            durations.append(d)
        if len(self._worst) < self._keep or wall_us > self._worst[0][0]:
            self._seq += 1
            detail = {"t_s": marks[self._first_work] / 1e9, "cycle_us": wall_us, "cpu_us": cpu_us,
                      "stages_us": {n: d / 1e3 for n, d in zip(self.names, durations) if d > 0}}
            item = (wall_us, self._seq, detail)
            if len(self._worst) < self._keep:
                heapq.heappush(self._worst, item)
            else:
                heapq.heapreplace(self._worst, item)

    def summary(self) -> dict:
        return {"cycle_us": self.cycle_us.summary(), "cpu_us": self.cpu_us.summary(),
                "stages_us": {name: h.summary() for name, h in self.stage_us.items()},
                "worst_cycles": [d for _, _, d in sorted(self._worst, key=lambda item: -item[0])]}
