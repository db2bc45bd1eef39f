"""Secant to tangent (ecu/slope.py) against the tyre curves themselves."""

from __future__ import annotations

import math

import pytest

from ecu.slope import ratio_at, tangent_from_secant, tangent_from_secant_all_roads


@pytest.mark.parametrize("road_id", ["dry", "wet", "cobble"])
@pytest.mark.parametrize("slip", [0.002, 0.01, 0.03, 0.06])
def test_a_road_s_own_secant_gives_its_tangent(tyres, road_id, slip):
    tyre = tyres[road_id]
    secant = tyre.friction(slip) / slip
    assert tangent_from_secant(secant, tyre, slip) == pytest.approx(tyre.slope(slip), rel=1e-12)
    # independent of any active model: the road whose secant it is gives the ratio
    assert tangent_from_secant_all_roads(secant, list(tyres.values()), slip) == pytest.approx(tyre.slope(slip),
                                                                                             rel=1e-9)


def test_between_two_roads_the_ratio_is_interpolated_in_log_secant(tyres):
    slip = 0.03
    wet, dry = tyres["wet"], tyres["dry"]
    s_wet, s_dry = wet.friction(slip) / slip, dry.friction(slip) / slip
    secant = math.sqrt(s_wet * s_dry)           # half-way in log secant
    expected = secant * 0.5 * (ratio_at(wet, slip) + ratio_at(dry, slip))
    assert tangent_from_secant_all_roads(secant, [dry, wet, tyres["cobble"]], slip) == pytest.approx(expected)
    # beyond the stiffest road: its ratio; the active model's conversion uses its own
    assert tangent_from_secant_all_roads(3 * s_dry, [dry, wet], slip) == pytest.approx(3 * s_dry * ratio_at(dry, slip))
    assert tangent_from_secant(secant, wet, slip) == pytest.approx(secant * ratio_at(wet, slip))


def test_in_the_linear_region_the_model_does_not_matter(tyres):
    for model in tyres.values():
        assert tangent_from_secant(12.0, model, 5e-5) == 12.0
        assert tangent_from_secant_all_roads(12.0, list(tyres.values()), 5e-5) == 12.0
