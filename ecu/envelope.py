"""Output envelope of the compensation torque: absolute and rate limits.

Like a panda safety model bounds every actuator command, every torque the ECU sends passes
through here, including the ramp to zero of the safe state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TorqueEnvelope:
    max_abs_nm: float
    max_rate_nm_s: float

    def limit(self, requested_nm: float, previous_nm: float, dt_s: float) -> float:
        """Clamp ``requested_nm`` to |u| <= max_abs and |u - previous| <= max_rate * dt.

        A non-finite request is treated as a request for zero: it can never pass.
        """
        if not math.isfinite(requested_nm):
            requested_nm = 0.0
        step = self.max_rate_nm_s * dt_s
        target = min(max(requested_nm, -self.max_abs_nm), self.max_abs_nm)
        return min(max(target, previous_nm - step), previous_nm + step)
