"""Magic-formula tyre: friction coefficient as a function of the driving slip ratio."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class MagicFormula:
    """``mu(s) = d sin(c atan(b s - e (b s - atan(b s))))`` (paper eq. 1, plant-spec roads).

    A road is data: its name and the four coefficients.
    """

    b: float
    c: float
    d: float
    e: float

    def friction(self, slip: float) -> float:
        """Friction coefficient mu at the slip ratio ``slip`` (dimensionless)."""
        bs = self.b * slip
        phi = bs - self.e * (bs - math.atan(bs))
        return self.d * math.sin(self.c * math.atan(phi))

    def slope(self, slip: float) -> float:
        """Tangent slope d mu / d s at ``slip``: the quantity Table I switches on."""
        bs = self.b * slip
        phi = bs - self.e * (bs - math.atan(bs))
        dphi = self.b * (1.0 - self.e) + self.e * self.b / (1.0 + bs * bs)
        return self.d * math.cos(self.c * math.atan(phi)) * self.c / (1.0 + phi * phi) * dphi

    def peak_slip(self) -> float:
        """Slip at which mu peaks (bisection on the slope over 0..1)."""
        lo, hi = 0.0, 1.0
        if self.slope(hi) > 0.0:
            return hi
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.slope(mid) > 0.0 else (lo, mid)
        return 0.5 * (lo + hi)

    def slip_at_friction(self, mu: float) -> float:
        """Smallest slip on the rising branch with friction ``mu``; raises beyond the peak."""
        s_peak = self.peak_slip()
        if not 0.0 <= mu <= self.friction(s_peak):
            raise ValueError(f"friction {mu:.3f} is outside 0..peak {self.friction(s_peak):.3f}")
        lo, hi = 0.0, s_peak
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.friction(mid) < mu else (lo, mid)
        return 0.5 * (lo + hi)
