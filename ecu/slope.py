"""The RLS secant turned into the tangent slope the switch and the model need (eq. 17-19).

The RLS (rls.py) fits mu = theta s through the origin: theta is the *secant* mu / s, while
Table I's bands and the Jacobian (eq. 3) take the *tangent* d mu / d s.  A tyre curve gives
the ratio of the two at a slip; which curve, is the choice here:

    active     the road model of the active regime (the paper's structure)
    all_roads  independent of the active regime: the ratio interpolated (in log secant)
               between the two road models whose secant at the measured slip brackets theta

In the linear region (small slip) the ratio is 1 for every curve and the choice does not
matter; it does during a tip-in.  The active model biases the estimate toward the true road,
not toward staying (a dry model on wet asphalt reads the wet slope lower, a wet model on
cobble reads it lower too), which all_roads gives up; the tune report and the README compare
both on the suites.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from antishuffle.physics import MagicFormula

MIN_SLIP = 1e-4       # below this the ratio is 1 to round-off


def ratio_at(road: MagicFormula, slip: float) -> float:
    """Tangent over secant of ``road`` at ``slip``."""
    return road.slope(slip) * slip / road.friction(slip)


def tangent_from_secant(secant: float, road: MagicFormula, slip: float) -> float:
    """The secant times ``road``'s tangent/secant ratio at ``slip`` (exact when the road is
    the modelled one)."""
    if slip < MIN_SLIP:
        return secant
    return secant * ratio_at(road, slip)


def tangent_from_secant_all_roads(secant: float, roads: Sequence[MagicFormula], slip: float) -> float:
    """The secant times the ratio interpolated, in log secant, between the road models whose
    secants at ``slip`` bracket it (the nearest one's beyond the ends)."""
    if slip < MIN_SLIP or secant <= 0.0:
        return secant
    points = sorted((math.log(road.friction(slip) / slip), ratio_at(road, slip)) for road in roads)
    x = math.log(secant)
    if x <= points[0][0]:
        return secant * points[0][1]
    for (x0, r0), (x1, r1) in zip(points, points[1:]):
        if x <= x1:
            w = (x - x0) / (x1 - x0) if x1 > x0 else 0.0
            return secant * (r0 + w * (r1 - r0))
    return secant * points[-1][1]
