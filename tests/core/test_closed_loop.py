"""The paper's experiment, closed loop, on the `paper` scenario with its own noise seed:
what the README claims for ALQT against no control and against the fixed controllers.

Each controller runs once per module (a run is a few seconds).
"""

from __future__ import annotations

import numpy as np
import pytest

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import compute_metrics
from ecu.controller import available_modes

pytestmark = pytest.mark.slow

ROADS = ("dry", "wet", "cobble")


@pytest.fixture(scope="module")
def runs(scenario, settings):
    """mode -> (trace, metrics per road segment), for none, every flqt-<road> and alqt."""
    out = {}
    for mode in available_modes(settings):
        trace = run_closed_loop(scenario, settings, mode, seed=scenario.noise.seed)
        out[mode] = (trace, compute_metrics(trace, settings.regimes))
    return out


def _metric(runs, mode, road, name) -> float:
    value = runs[mode][1][road][name]
    assert value is not None, f"{mode} {road} {name} is not finite"
    return value


def test_print_metrics(runs):
    """The numbers the other tests judge (run with -s to see them)."""
    names = ("residual_rms", "overshoot", "speed_err_rms", "switch_ok")
    for mode, (_, metrics) in runs.items():
        cells = "  ".join(f"{road}: " + " ".join(f"{metrics[road][n]:.4f}" if metrics[road][n] is not None
                                                 else "None" for n in names) for road in ROADS)
        print(f"{mode:12s} {cells}")
    assert set(runs) == {"none", "alqt", *(f"flqt-{road}" for road in ROADS)}
    assert all(set(metrics) == set(ROADS) for _, metrics in runs.values())


def test_alqt_halves_the_dry_asphalt_shuffle(runs):
    for name in ("residual_rms", "overshoot"):
        alqt, none = _metric(runs, "alqt", "dry", name), _metric(runs, "none", "dry", name)
        assert alqt <= 0.5 * none, f"dry {name}: alqt {alqt:.4f} vs none {none:.4f}"


@pytest.mark.parametrize("road", ROADS)
def test_alqt_tracks_speed_no_worse_than_controllers_designed_for_other_roads(runs, road):
    alqt = _metric(runs, "alqt", road, "speed_err_rms")
    for other in ROADS:
        if other != road:
            fixed = _metric(runs, f"flqt-{other}", road, "speed_err_rms")
            assert alqt <= fixed, f"{road}: alqt {alqt:.4f} m/s vs flqt-{other} {fixed:.4f} m/s"


@pytest.mark.parametrize("road", ROADS)
def test_alqt_selects_the_right_weight_set(runs, road):
    assert _metric(runs, "alqt", road, "switch_ok") > 0.5


def test_fixed_controllers_keep_their_weight_set(runs):
    """flqt-<road> is the right set on its own road all the time and on no other."""
    for road in ROADS:
        metrics = runs[f"flqt-{road}"][1]
        for segment in ROADS:
            assert metrics[segment]["switch_ok"] == (1.0 if segment == road else 0.0)


def test_commands_stay_finite_and_enveloped(runs, settings):
    env = settings.envelope
    for mode, (trace, _) in runs.items():
        u = trace.ecu_compensation_nm
        assert np.all(np.isfinite(u)), mode
        assert np.abs(u).max() <= env.max_abs_nm, mode
        assert np.abs(np.diff(u)).max() <= env.max_rate_nm_s * settings.period_s + 1e-9, mode
        assert np.all(np.isfinite(trace.accel_m_s2)), mode
    assert np.all(runs["none"][0].ecu_compensation_nm == 0.0)
