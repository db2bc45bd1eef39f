"""The metrics of docs/metrics.md, per road segment, from a closed-loop trace.

Window per segment: [tip-in, tip-in + 1.8 s], the tip-in being the first rising demand step
inside the segment.  Names are exactly those of docs/metrics.md; ``ring_frequency_hz`` and
``damping_ratio`` (``ringing``) characterize the shuffle mode (docs/metrics.md) as the
spec does for the uncontrolled car ("rings at about 2.8 Hz with a damping ratio near 0.12");
``switch_delay_s`` is how long after a segment's start the switch first chose its weights.

``shuffle_rms`` and ``residual_rms`` band-pass the whole acceleration, so they also count
the band-pass response of the tip-in step itself, which a rigid driveline shows as well
(0.03 m/s^2 of ``residual_rms`` on every road of ``paper``).  The ``_vs_rigid`` pair
band-passes the difference from the rigid-driveline reference instead: the shuffle alone.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.signal import butter, find_peaks, sosfiltfilt

from plant_sim.plant import RK4_STABILITY_LIMIT, slip_pole_rad_s
from plant_sim.trace import Trace
from ecu.regimes import Regime, classify

WINDOW_S = 1.8
RINGING_FROM_S = 0.5
OVERSHOOT_SPAN_S = 1.0
SETTLED_SPAN_S = 0.1          # the settled acceleration: mean over the window's last 0.1 s
SHUFFLE_BAND_HZ = (1.0, 10.0)
RING_PEAK_SHARE = 0.01        # a peak below 1 % of the largest is no longer ringing

METRIC_NAMES = ("shuffle_rms", "residual_rms", "shuffle_vs_rigid_rms", "residual_vs_rigid_rms", "overshoot",
                "speed_err_rms", "wheel_err_rms", "t90", "slope_mae", "switch_ok")
RING_NAMES = ("ring_frequency_hz", "damping_ratio")
EXTRA_NAMES = RING_NAMES + ("switch_delay_s",)  # in the JSON, not in the paper's table
METRIC_UNITS = {  # as docs/metrics.md gives them; "1" is dimensionless, a fraction is of the ECU's periods
    "shuffle_rms": "m/s^2", "residual_rms": "m/s^2", "shuffle_vs_rigid_rms": "m/s^2",
    "residual_vs_rigid_rms": "m/s^2", "overshoot": "m/s^2", "speed_err_rms": "m/s",
    "wheel_err_rms": "rad/s", "t90": "s", "slope_mae": "1", "switch_ok": "fraction",
    "ring_frequency_hz": "Hz", "damping_ratio": "1", "switch_delay_s": "s",
}


@functools.lru_cache(maxsize=8)
def _band_sos(dt_s: float) -> np.ndarray:
    # designing the filter costs more than running it over a 10 s trace: once per step size
    return butter(2, SHUFFLE_BAND_HZ, btype="bandpass", fs=1.0 / dt_s, output="sos")


def shuffle_band(accel_m_s2: np.ndarray, dt_s: float) -> np.ndarray:
    """Zero-phase 1-10 Hz band-pass (2nd-order Butterworth, forward-backward); along the last
    axis, so that several signals go through in one call."""
    return sosfiltfilt(_band_sos(float(dt_s)), accel_m_s2, axis=-1)


def ringing(t_s: np.ndarray, band_m_s2: np.ndarray) -> tuple[float, float]:
    """Frequency (Hz) and damping ratio of the ringing in one window of the band-passed
    acceleration: its positive peaks from the largest on, while each stays above
    ``RING_PEAK_SHARE`` of the largest; f = (n - 1) / (t_n - t_1), the mean log decrement
    delta = ln(a_1 / a_n) / (n - 1) and zeta = delta / sqrt(4 pi^2 + delta^2). NaN, NaN
    with fewer than two such peaks (no ringing to measure)."""
    peaks, _ = find_peaks(band_m_s2)
    amplitudes = band_m_s2[peaks]
    if peaks.size == 0 or amplitudes.max() <= 0.0:
        return math.nan, math.nan
    first = int(np.argmax(amplitudes))
    last = first
    while last + 1 < peaks.size and amplitudes[last + 1] > RING_PEAK_SHARE * amplitudes[first]:
        last += 1
    if last == first:
        return math.nan, math.nan
    n = last - first
    frequency = n / float(t_s[peaks[last]] - t_s[peaks[first]])
    delta = math.log(amplitudes[first] / amplitudes[last]) / n
    return frequency, delta / math.sqrt(4.0 * math.pi ** 2 + delta ** 2)


def accel_vs_rigid_m_s2(trace: Trace) -> np.ndarray:
    """The car's acceleration minus the rigid-driveline reference's.

    The reference's acceleration is the time derivative of its recorded speed (second-order
    central differences, one-sided at the ends).  At the 0.5 ms plant step this agrees with
    eq. 1's x4' evaluated on the reference state to 1e-5 m/s^2 in the band-passed RMS."""
    return trace.accel_m_s2 - np.gradient(trace.ref_vehicle_speed_m_s, trace.t_s)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


def segment_bounds(trace: Trace) -> list[tuple[str, float, float]]:
    """(key, start_s, end_s) of each contiguous road segment; a road met again gets '-2', ...."""
    idx = trace.road_index
    changes = np.flatnonzero(np.diff(idx)) + 1
    starts = np.concatenate([[0], changes])
    ends = np.concatenate([changes, [idx.size]])
    seen: dict[str, int] = {}
    out = []
    for a, b in zip(starts, ends):
        road = trace.road_ids[idx[a]]
        seen[road] = seen.get(road, 0) + 1
        key = road if seen[road] == 1 else f"{road}-{seen[road]}"
        end_s = trace.t_s[b] if b < idx.size else trace.t_s[-1] + (trace.t_s[1] - trace.t_s[0])
        out.append((key, float(trace.t_s[a]), float(end_s)))
    return out


def _name_index(name: str, trace: Trace) -> int:
    return trace.regime_names.index(name) if name in trace.regime_names else -1


def segment_road(key: str, road_ids: tuple[str, ...]) -> str:
    """The road of a segment key of ``segment_bounds`` ('wet', 'wet-2', ...)."""
    return key if key in road_ids else key.rsplit("-", 1)[0]


def road_regime_index(road: str, trace: Trace, regimes: tuple[Regime, ...]) -> int | None:
    """Index (in ``trace.regime_names``; -1 if the trace cannot name it) of the weight set
    designed for ``road``: the one named after it, else the one that assumes its road model;
    None if no set is."""
    for match in (lambda r: r.name == road, lambda r: r.road_model == road):
        for regime in regimes:
            if match(regime):
                return _name_index(regime.name, trace)
    return None


def coverage_notes(trace: Trace) -> list[str]:
    """What the run did not cover that its scenario asked for: a road segment never reached
    (a road by distance beyond where the car got), a tip-in too late for its whole window.
    The rules a scenario file can break by itself are checked at load; these depend on the run."""
    notes = []
    dt = float(trace.t_s[1] - trace.t_s[0])
    end_s = float(trace.t_s[-1]) + dt
    driven = set(np.unique(trace.road_index).tolist())
    for index, road in enumerate(trace.road_ids):
        if index not in driven:
            notes.append(f"road_sequence[{index}] ({road}) was never reached in the {end_s:g} s of the run, "
                         f"so it has no row")
    for key, start, end in segment_bounds(trace):
        tip = next((tip for tip in trace.tip_ins_s if start <= tip < end), None)
        if tip is not None and tip + WINDOW_S > end_s:
            notes.append(f"{key}: the tip-in at {tip:g} s leaves {end_s - tip:.2f} s of its {WINDOW_S:g} s window "
                         f"before the end of the run: its row covers the shorter window")
    return notes


# plant steps that divide every ECU period of the shipped configurations (20 ms), largest first
_PLANT_STEPS_S = (1e-3, 5e-4, 4e-4, 2.5e-4, 2e-4, 1e-4, 5e-5, 2.5e-5)


def plant_step_problem(trace: Trace, params, plant_step_s: float) -> str | None:
    """Why the run's plant integration cannot be trusted, or None: RK4 at ``plant_step_s``
    beyond its stability limit against the tyre-slip pole somewhere in the run (a slow car on
    a grippy road: the pole scales as 1/v), with the step that would be stable."""
    pole = slip_pole_rad_s(trace, params)
    over = pole * plant_step_s > RK4_STABILITY_LIMIT
    if not over.any():
        return None
    first = int(np.argmax(over))
    worst = float(pole.max())
    stable = next((h for h in _PLANT_STEPS_S if h * worst <= 0.8 * RK4_STABILITY_LIMIT), _PLANT_STEPS_S[-1])
    return (f"the plant's {plant_step_s * 1e3:g} ms RK4 step is beyond its stability limit for "
            f"{int(over.sum()) * plant_step_s:.2f} s of the run, from t = {trace.t_s[first]:.2f} s on "
            f"{trace.road_ids[trace.road_index[first]]} at {trace.vehicle_speed_m_s[first]:.2f} m/s "
            f"(h |lambda| up to {worst * plant_step_s:.2f} > {RK4_STABILITY_LIMIT}): its metrics are not "
            f"trustworthy; set plant_step_s = {stable:g} in the scenario (docs/plant-spec.md)")


def run_notes(trace: Trace, params, plant_step_s: float) -> tuple[list[str], bool]:
    """What a command prints below a run's table (coverage_notes and the plant_step_problem),
    and whether the run's plant can be trusted (no such problem)."""
    problem = plant_step_problem(trace, params, plant_step_s)
    return coverage_notes(trace) + ([problem] if problem else []), problem is None


def _correct_regime(road: str, true_slope: np.ndarray, trace: Trace,
                    regimes: tuple[Regime, ...]) -> np.ndarray:
    """Index of the weight set designed for ``road``; for a road no set is designed for, the
    Table I row its true slope falls in, sample by sample.  A weight set the trace cannot
    name (a bus trace knows the names ``ASC_Status.RoadClass`` carries) is index -1: never
    matched."""
    designed = road_regime_index(road, trace, regimes)
    if designed is not None:
        return np.full(true_slope.shape, designed)
    return np.array([_name_index(classify(s, regimes), trace) for s in true_slope], dtype=int)


def correct_regime_fraction(trace: Trace, regimes: tuple[Regime, ...]) -> float | None:
    """``switch_ok`` over the whole run: the fraction of ECU periods with the true road's set."""
    if trace.ecu_t_s.size == 0:
        return None
    ok = 0
    for index, road in enumerate(trace.road_ids):
        here = trace.ecu_road_index == index
        if here.any():
            ok += int(np.sum(trace.ecu_regime_index[here] == _correct_regime(road, trace.ecu_true_slope[here],
                                                                            trace, regimes)))
    return ok / trace.ecu_t_s.size


def window_roads(trace: Trace) -> dict[str, tuple[str, ...]]:
    """Per segment key: the roads under the car during its metrics window, in order (more
    than one: a road change during the tip-in)."""
    out = {}
    t = trace.t_s
    for key, start, end in segment_bounds(trace):
        tips = [tip for tip in trace.tip_ins_s if start <= tip < end]
        if not tips:
            out[key] = ()
            continue
        win = (t >= tips[0]) & (t < tips[0] + WINDOW_S)
        seen = trace.road_index[win]
        order = seen[np.r_[0, np.flatnonzero(seen[1:] != seen[:-1]) + 1]] if seen.size else ()
        out[key] = tuple(trace.road_ids[i] for i in order)
    return out


def _t90_s(tip_s: float, t_s: np.ndarray, v_m_s: np.ndarray, v_ref_m_s: np.ndarray) -> float | None:
    """Time from the tip-in until the car has gained 90 % of the speed the reference
    gains over the window; None when it never does, or when the reference gains none (drag
    beyond the tip-in's torque: a speed that falls has no rise time, and ``v - v0 >= 0.9 *
    gain`` would hold at once)."""
    gain = v_ref_m_s[-1] - v_ref_m_s[0]
    if not gain > 0.0:
        return None
    reached = np.flatnonzero(v_m_s - v_m_s[0] >= 0.9 * gain)
    return float(t_s[reached[0]] - tip_s) if reached.size else None


def compute_metrics(trace: Trace, regimes: tuple[Regime, ...]) -> dict[str, dict[str, float | None]]:
    """Metrics per segment key; ``regimes`` are the ECU's Table I rows (for ``switch_ok``)."""
    dt = float(trace.t_s[1] - trace.t_s[0])
    band, band_vs_rigid = shuffle_band(np.stack([trace.accel_m_s2, accel_vs_rigid_m_s2(trace)]), dt)
    t = trace.t_s
    results: dict[str, dict[str, float | None]] = {}
    for key, start, end in segment_bounds(trace):
        road = segment_road(key, trace.road_ids)
        m: dict[str, float | None] = {name: math.nan for name in METRIC_NAMES + EXTRA_NAMES}
        tips = [tip for tip in trace.tip_ins_s if start <= tip < end]
        if tips:
            tip = tips[0]
            win = (t >= tip) & (t < tip + WINDOW_S)
            ring = (t >= tip + RINGING_FROM_S) & (t < tip + WINDOW_S)
            first = (t >= tip) & (t < tip + OVERSHOOT_SPAN_S)
            settled = (t >= tip + WINDOW_S - SETTLED_SPAN_S) & (t < tip + WINDOW_S)
            m["shuffle_rms"] = _rms(band[win])
            m["residual_rms"] = _rms(band[ring])
            m["shuffle_vs_rigid_rms"] = _rms(band_vs_rigid[win])
            m["residual_vs_rigid_rms"] = _rms(band_vs_rigid[ring])
            # a run that ends before the settled span has no settled acceleration to compare
            m["overshoot"] = (float(np.max(trace.accel_m_s2[first]) - np.mean(trace.accel_m_s2[settled]))
                              if settled.any() else None)
            m["speed_err_rms"] = _rms(trace.vehicle_speed_m_s[win] - trace.ref_vehicle_speed_m_s[win])
            m["wheel_err_rms"] = _rms(trace.wheel_speed_rad_s[win] - trace.ref_wheel_speed_rad_s[win])
            m["t90"] = _t90_s(tip, t[win], trace.vehicle_speed_m_s[win], trace.ref_vehicle_speed_m_s[win])
            m["ring_frequency_hz"], m["damping_ratio"] = ringing(t[win], band[win])
        ecu_seg = (trace.ecu_t_s >= start) & (trace.ecu_t_s < end)
        est = trace.ecu_slope_estimate[ecu_seg]
        ok = np.isfinite(est)
        m["slope_mae"] = float(np.mean(np.abs(est[ok] - trace.ecu_true_slope[ecu_seg][ok]))) if ok.any() else math.nan
        correct = _correct_regime(road, trace.ecu_true_slope[ecu_seg], trace, regimes)
        chosen = trace.ecu_regime_index[ecu_seg] == correct
        m["switch_ok"] = float(np.mean(chosen)) if ecu_seg.any() else math.nan
        # how long after the segment's start the switch first chose the segment's weights
        m["switch_delay_s"] = float(trace.ecu_t_s[ecu_seg][np.argmax(chosen)] - start) if chosen.any() else math.nan
        results[key] = {name: (None if value is None or not math.isfinite(value) else value)
                        for name, value in m.items()}
    return results
