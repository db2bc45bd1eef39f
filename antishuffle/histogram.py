"""Percentiles in fixed memory: a histogram with logarithmic bins.

A service that runs for hours must not keep every cycle's timing in a list.  Bins are
spaced by ``ratio`` (0.5 % by default) from ``low`` to ``high``; a percentile is the upper
edge of the bin it falls in, so it is exact to within ``ratio``.  Values below ``low``
count in the first bin, above ``high`` in the last; the true minimum and maximum are kept.
"""

from __future__ import annotations

import math
from array import array

import numpy as np


class LogHistogram:
    def __init__(self, low: float = 1e-3, high: float = 1e7, ratio: float = 1.005) -> None:
        self._log_low = math.log(low)
        self._log_ratio = math.log(ratio)
        n = int(math.ceil((math.log(high) - self._log_low) / self._log_ratio)) + 1
        # a flat C array of counts, not numpy: add() runs in the 20 ms task, and an item
        # update of an array.array costs a third of a numpy one
        self._counts = array("q", bytes(8 * n))
        self._last = n - 1
        self._edges = np.exp(self._log_low + self._log_ratio * np.arange(1, n + 1))
        self.count = 0
        self.minimum = math.inf
        self.maximum = -math.inf

    def add(self, value: float) -> None:
        if not math.isfinite(value):
            return
        index = 0 if value <= 0.0 else int((math.log(value) - self._log_low) / self._log_ratio)
        self._counts[0 if index < 0 else (index if index < self._last else self._last)] += 1
        self.count += 1
        if value < self.minimum:
            self.minimum = value
        if value > self.maximum:
            self.maximum = value

    def percentile(self, q: float) -> float | None:
        if self.count == 0:
            return None
        rank = q / 100.0 * self.count
        index = int(np.searchsorted(np.cumsum(np.frombuffer(self._counts, dtype=np.int64)), max(rank, 1), side="left"))
        return float(min(self._edges[index], self.maximum))

    def count_above(self, value: float) -> int:
        """How many values were above ``value`` (to within a bin's width)."""
        if value <= 0.0:
            return self.count
        index = int((math.log(value) - self._log_low) / self._log_ratio) + 1
        return int(np.frombuffer(self._counts, dtype=np.int64)[max(index, 0):].sum())

    def summary(self) -> dict:
        return {"p50": self.percentile(50), "p99": self.percentile(99),
                "max": None if self.count == 0 else float(self.maximum), "n": self.count}
