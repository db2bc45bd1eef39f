"""The shuffle metrics against traces with a known answer.

A synthetic run: one road, one tip-in at 2 s, 6 s long at the plant's 0.5 ms step.  The
rigid-driveline reference accelerates along a smooth curve; the car is the reference plus
a chosen disturbance of its acceleration.  Against itself the reference scores 0 in the
``_vs_rigid`` metrics; a sinusoid added to it scores its own RMS through the 1-10 Hz
band-pass (the zero-phase filter's gain |H(f)|^2), over the window or from tip-in + 0.5 s.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.signal import butter, sosfreqz

from antishuffle.apps.cli import main as cli_main
from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import (
    RINGING_FROM_S,
    SHUFFLE_BAND_HZ,
    WINDOW_S,
    accel_vs_rigid_m_s2,
    compute_metrics,
    plant_step_problem,
    shuffle_band,
)
from antishuffle.resources import config_file
from plant_sim.trace import Trace

DT_S = 0.0005
DURATION_S = 6.0
TIP_IN_S = 2.0
ECU_DT_S = 0.02


def _reference(t: np.ndarray, before_m_s2: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """(speed, acceleration) of a smooth tip-in: the acceleration rises by 1.2 m/s^2 from
    ``before_m_s2`` with a 0.15 s time constant after the tip-in (what a rigid driveline does)."""
    tau = 0.15
    after = np.clip(t - TIP_IN_S, 0.0, None)
    accel = before_m_s2 + 1.2 * (1.0 - np.exp(-after / tau))
    speed = 5.0 + before_m_s2 * t + 1.2 * (after - tau * (1.0 - np.exp(-after / tau)))
    return speed, accel


def _trace(extra_accel_m_s2: np.ndarray | None = None, *, before_m_s2: float = 0.3,
           duration_s: float = DURATION_S) -> Trace:
    t = np.arange(round(duration_s / DT_S)) * DT_S
    v_ref, a_ref = _reference(t, before_m_s2)
    extra = np.zeros_like(t) if extra_accel_m_s2 is None else extra_accel_m_s2
    ecu_t = np.arange(round(duration_s / ECU_DT_S)) * ECU_DT_S
    nan_ecu = np.full(ecu_t.shape, np.nan)
    return Trace(
        scenario="synthetic", controller="none", road_ids=("dry",), regime_names=("none", "dry"),
        tip_ins_s=[TIP_IN_S], t_s=t, engine_speed_rad_s=np.zeros_like(t),
        wheel_speed_rad_s=v_ref / 0.3, shaft_twist_rad=np.zeros_like(t),
        # the car's speed is not what the shuffle metrics read: only its acceleration
        vehicle_speed_m_s=v_ref, accel_m_s2=a_ref + extra, engine_torque_nm=np.zeros_like(t),
        demand_torque_nm=np.zeros_like(t), true_slope=np.zeros_like(t),
        ref_wheel_speed_rad_s=v_ref / 0.3, ref_vehicle_speed_m_s=v_ref,
        road_index=np.zeros(t.shape, dtype=np.int32), ecu_t_s=ecu_t, ecu_compensation_nm=nan_ecu,
        ecu_slope_estimate=nan_ecu, ecu_true_slope=nan_ecu,
        ecu_regime_index=np.zeros(ecu_t.shape, dtype=np.int32),
        ecu_road_index=np.zeros(ecu_t.shape, dtype=np.int32))


def _band_gain(freq_hz: float) -> float:
    """|H(f)|^2 of the forward-backward 2nd-order Butterworth band-pass at ``freq_hz``."""
    sos = butter(2, SHUFFLE_BAND_HZ, btype="bandpass", fs=1.0 / DT_S, output="sos")
    _, h = sosfreqz(sos, worN=[freq_hz], fs=1.0 / DT_S)
    return float(abs(h[0]) ** 2)


def _sine_rms(amplitude: float, freq_hz: float, start_s: float, end_s: float) -> float:
    t = np.arange(round(DURATION_S / DT_S)) * DT_S
    window = (t >= start_s) & (t < end_s)
    return float(np.sqrt(np.mean(np.square(amplitude * np.sin(2 * math.pi * freq_hz * t[window])))))


def test_reference_acceleration_is_the_derivative_of_its_speed():
    trace = _trace()
    assert np.max(np.abs(accel_vs_rigid_m_s2(trace))) < 2e-3      # at the kink of the tip-in only
    assert np.median(np.abs(accel_vs_rigid_m_s2(trace))) < 1e-6


def test_the_reference_against_itself_scores_zero(settings):
    m = compute_metrics(_trace(), settings.regimes)["dry"]
    assert m["shuffle_vs_rigid_rms"] < 1e-5
    assert m["residual_vs_rigid_rms"] < 1e-5
    # ... while the band-passed acceleration alone counts the tip-in step itself
    assert m["shuffle_rms"] > 0.05
    assert m["residual_rms"] > 0.01


@pytest.mark.parametrize("freq_hz", [math.sqrt(10.0), 2.0, 6.0])
def test_a_sinusoid_added_to_the_reference_scores_its_rms_through_the_band_pass(settings, freq_hz):
    t = np.arange(round(DURATION_S / DT_S)) * DT_S
    amplitude = 0.4
    m = compute_metrics(_trace(amplitude * np.sin(2 * math.pi * freq_hz * t)), settings.regimes)["dry"]
    gain = _band_gain(freq_hz)
    expected_window = gain * _sine_rms(amplitude, freq_hz, TIP_IN_S, TIP_IN_S + WINDOW_S)
    expected_ringing = gain * _sine_rms(amplitude, freq_hz, TIP_IN_S + RINGING_FROM_S, TIP_IN_S + WINDOW_S)
    assert m["shuffle_vs_rigid_rms"] == pytest.approx(expected_window, rel=5e-3)
    assert m["residual_vs_rigid_rms"] == pytest.approx(expected_ringing, rel=5e-3)
    if freq_hz == math.sqrt(10.0):     # the band's centre: the filter passes it whole
        assert gain == pytest.approx(1.0, abs=1e-9)
        assert m["shuffle_vs_rigid_rms"] == pytest.approx(amplitude / math.sqrt(2.0), rel=0.02)


@pytest.mark.parametrize("freq_hz", [0.1, 60.0])
def test_a_sinusoid_outside_the_band_hardly_counts(settings, freq_hz):
    t = np.arange(round(DURATION_S / DT_S)) * DT_S
    amplitude = 0.4
    m = compute_metrics(_trace(amplitude * np.sin(2 * math.pi * freq_hz * t)), settings.regimes)["dry"]
    assert m["shuffle_vs_rigid_rms"] < 0.02 * amplitude


def test_t90_is_when_the_speed_has_gained_90_percent_of_the_reference_gain(settings):
    """The car is the reference: t90 is where the reference's own speed curve crosses 90 % of
    its gain over the window, to one plant step."""
    t_end = TIP_IN_S + WINDOW_S - DT_S                     # the window's last sample
    v = lambda t_s: _reference(np.array([t_s]))[0][0]      # noqa: E731
    expected = brentq(lambda t_s: v(t_s) - v(TIP_IN_S) - 0.9 * (v(t_end) - v(TIP_IN_S)), TIP_IN_S, t_end) - TIP_IN_S
    t90 = compute_metrics(_trace(), settings.regimes)["dry"]["t90"]
    assert expected <= t90 < expected + DT_S


def test_t90_is_none_when_the_reference_loses_speed(settings):
    """Drag beyond the tip-in: the reference decelerates, -1.5 m/s^2 easing to -0.3, so the
    speed has no rise time (it was reported as 0.000: v - v0 >= 0.9 * gain held at once)."""
    trace = _trace(before_m_s2=-1.5)
    assert trace.ref_vehicle_speed_m_s[-1] < trace.ref_vehicle_speed_m_s[0]
    assert compute_metrics(trace, settings.regimes)["dry"]["t90"] is None


def test_a_run_ending_before_the_settled_span_has_no_overshoot_and_no_warning(settings):
    """The window is cut by the end of the run before its last 0.1 s: no settled acceleration,
    so no overshoot (numpy's 'Mean of empty slice' reached stderr)."""
    trace = _trace(duration_s=TIP_IN_S + WINDOW_S - 0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = compute_metrics(trace, settings.regimes)["dry"]
    assert m["overshoot"] is None
    assert m["shuffle_rms"] > 0.05 and m["t90"] is not None       # the rest of the cut window still counts


@pytest.mark.slow
def test_on_wet_asphalt_the_wind_up_is_most_of_the_shuffle(scenario, settings):
    """The README's floor on wet: over half the band-passed energy of the uncontrolled wet
    window of `paper` lies in its first 0.15 s (the shaft winding up while the car lags the
    rigid reference), and that part alone is more than 0.7 of the window's RMS."""
    trace = run_closed_loop(scenario, settings, "none", seed=1)
    t = trace.t_s
    band = shuffle_band(accel_vs_rigid_m_s2(trace), float(t[1] - t[0]))
    tip = next(tip for tip in trace.tip_ins_s if 3.34 <= tip < 6.68)      # the wet segment's
    window = (t >= tip) & (t < tip + WINDOW_S)
    first = (t >= tip) & (t < tip + 0.15)
    share = np.sum(band[first] ** 2) / np.sum(band[window] ** 2)
    assert share > 0.5
    assert math.sqrt(np.sum(band[first] ** 2) / np.count_nonzero(window)) > 0.7 * math.sqrt(np.mean(band[window] ** 2))


def test_a_plant_step_beyond_rk4_stability_is_told_with_a_step_that_works(scenario, settings):
    """A car starting at 1 m/s on dry asphalt: the tyre-slip pole (~ -7200/v rad/s) takes the
    default 0.5 ms step out of RK4's stability region for the first few tenths of a second,
    and the metrics come out wrong without a word (dry shuffle_rms 11 % off).  The run says
    so and names a step; with that step the metrics are those of a 0.1 ms run."""
    slow = dataclasses.replace(scenario, initial_speed_m_s=1.0)

    def dry_shuffle(step_s: float) -> tuple[float, str | None]:
        sc = dataclasses.replace(slow, plant_step_s=step_s)
        trace = run_closed_loop(sc, settings, "none", noise=False)
        return compute_metrics(trace, settings.regimes)["dry"]["shuffle_rms"], \
            plant_step_problem(trace, sc.params, step_s)

    coarse, problem = dry_shuffle(5e-4)
    assert problem is not None and "0.5 ms RK4 step is beyond its stability limit" in problem
    suggested = float(problem.split("set plant_step_s = ")[1].split()[0])
    fine, fine_problem = dry_shuffle(1e-4)
    good, good_problem = dry_shuffle(suggested)
    assert fine_problem is None and good_problem is None
    assert abs(coarse - fine) > 0.05 * fine          # what the note is for
    assert good == pytest.approx(fine, rel=2e-3)
    paper = run_closed_loop(scenario, settings, "none", noise=False)
    assert plant_step_problem(paper, scenario.params, scenario.plant_step_s) is None


def test_simulate_exits_1_with_the_note_when_the_plant_step_was_unstable(tmp_path, capsys):
    text = config_file("scenarios/paper.toml").read_text()
    slow = tmp_path / "slow.toml"
    slow.write_text(re.sub(r"(?m)^initial_speed_m_s = .*$", "initial_speed_m_s = 1.0", text))
    assert cli_main(["simulate", "--scenario", str(slow), "--controller", "none"]) == 1
    out = capsys.readouterr().out
    assert "note: the plant's 0.5 ms RK4 step is beyond its stability limit" in out and "set plant_step_s = " in out
    assert cli_main(["simulate", "--scenario", "paper", "--controller", "none"]) == 0
