"""A fixed-rate loop on the monotonic clock (cf. openpilot's Ratekeeper).

``keep_time()`` sleeps to the next absolute deadline (so the mean period is exact and a late
cycle does not shift the following ones); ``lagging`` and ``remaining_s`` only measure.  The
clock and the sleep are injectable for tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class Ratekeeper:
    def __init__(self, period_s: float, *, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, start_s: float | None = None) -> None:
        if period_s <= 0.0:
            raise ValueError(f"period must be positive, got {period_s}")
        self.period_s = period_s
        self._clock = clock
        self._sleep = sleep
        self.next_deadline_s = (clock() if start_s is None else start_s) + period_s
        self.frame = 0
        self.missed_deadlines = 0

    @property
    def remaining_s(self) -> float:
        return self.next_deadline_s - self._clock()

    @property
    def lagging(self) -> bool:
        return self.remaining_s < 0.0

    def keep_time(self) -> bool:
        """Sleep until the next deadline; returns True if the deadline had already passed.
        When more than a whole period late, the schedule skips ahead instead of bursting."""
        remaining = self.remaining_s
        late = remaining < 0.0
        if late:
            self.missed_deadlines += 1
        else:
            self._sleep(remaining)
        self.advance()
        return late

    def advance(self) -> None:
        """Move to the next deadline without sleeping (for a caller that waited itself,
        e.g. in a receive with a timeout).  More than a period late: skip ahead."""
        if -self.remaining_s > self.period_s:
            self.next_deadline_s = self._clock()
        self.next_deadline_s += self.period_s
        self.frame += 1
