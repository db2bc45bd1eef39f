"""From many runs to a verdict: metrics per road class, ratios against no control, the
tuner's objectives and constraints, and the issue's targets.

A segment's metrics window belongs to the class of its road, or to ``change`` when the road
changes inside the window (a road change during a tip-in: the metrics then mix two roads, so
they are not counted for either).  Per class, every metric is the mean over the segments
(and noise seeds) of the runs; a ratio is that mean over the mean of the same runs without
control (mode ``none``, same scenarios and seeds), so that a few segments with almost no
shuffle cannot dominate it.

Objectives (both minimized):
    damping   mean over the classes of the damping ratios (shuffle_vs_rigid_rms,
              residual_vs_rigid_rms, overshoot), each clipped to [0, 3]
              (the search minimizes it plus penalties for violated constraints: ``penalized``)
    torque    RMS compensation [Nm], mean over the runs
Constraints (feasible when <= 0):
    speed     worst road's speed_err_rms - 0.05 m/s
    switch    0.95 - worst road's switch_ok
    no_worse  worst road's damping ratio - 1.05 (no road more than 5 % worse than no control)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

CHANGE = "change"
DAMPING = ("shuffle_vs_rigid_rms", "residual_vs_rigid_rms", "overshoot")
MEANS = DAMPING + ("shuffle_rms", "residual_rms", "speed_err_rms", "wheel_err_rms", "switch_ok")
SPEED_BOUND_M_S = 0.05
SWITCH_BOUND = 0.95
NO_WORSE_BOUND = 1.05
HALF = 0.5
RATIO_CLIP = 3.0
CONSTRAINTS = ("speed", "switch", "no_worse")


def segment_class(window_roads: tuple[str, ...], road: str) -> str:
    return CHANGE if len(window_roads) > 1 else road


@dataclass
class ClassFigures:
    means: dict[str, float | None]       # metric -> mean over the class's segments
    segments: int                        # segments with a metrics window
    ratios: dict[str, float | None]      # damping metric -> mean / mean without control


def class_means(results: Sequence) -> dict[str, tuple[dict[str, float | None], int]]:
    """Per class: the mean of every metric (``switch_ok`` over all segments of the road, the
    others over the segments with a window) and the number of windows."""
    values: dict[str, dict[str, list[float]]] = {}
    windows: dict[str, int] = {}
    order: list[str] = []          # classes in the order the runs meet them, "change" last
    for r in results:
        order += [road for road in r.segment_roads.values() if road not in order]
        for key, metrics in r.segments.items():
            road = r.segment_roads[key]
            cls = segment_class(r.window_roads.get(key, ()), road)
            has_window = bool(r.window_roads.get(key))
            if has_window:
                windows[cls] = windows.get(cls, 0) + 1
            for name in MEANS:
                value = metrics.get(name)
                if value is None or not math.isfinite(value):
                    continue
                target = road if name == "switch_ok" else cls
                if name != "switch_ok" and not has_window:
                    continue
                values.setdefault(target, {}).setdefault(name, []).append(value)
    out = {}
    classes = set(values) | set(windows)
    for cls in [c for c in order if c in classes] + sorted(classes - set(order)):
        vals = values.get(cls, {})
        out[cls] = ({name: (float(np.mean(vals[name])) if vals.get(name) else None) for name in MEANS},
                    windows.get(cls, 0))
    return out


def figures(results: Sequence, baseline: Sequence) -> dict[str, ClassFigures]:
    """Per class: means, window count and damping ratios against ``baseline`` (the same runs
    without control)."""
    mine, base = class_means(results), class_means(baseline)
    out = {}
    for cls, (means, count) in mine.items():
        ref = base.get(cls, ({}, 0))[0]
        ratios = {}
        for name in DAMPING:
            a, b = means.get(name), ref.get(name)
            ratios[name] = None if a is None or b is None or abs(b) < 1e-6 else a / b
        out[cls] = ClassFigures(means, count, ratios)
    return out


def compensation_rms_nm(results: Sequence) -> float:
    return float(np.mean([r.compensation_rms_nm for r in results])) if results else math.nan


def objectives(figs: dict[str, ClassFigures], torque_nm: float) -> tuple[float, float]:
    parts = []
    for cls, f in figs.items():
        ratios = [min(max(v, 0.0), RATIO_CLIP) for v in f.ratios.values() if v is not None]
        if ratios:
            parts.append(float(np.mean(ratios)))
    return (float(np.mean(parts)) if parts else math.inf), torque_nm


def constraints(figs: dict[str, ClassFigures]) -> dict[str, float]:
    roads = {cls: f for cls, f in figs.items() if cls != CHANGE}
    speed = [f.means["speed_err_rms"] for f in roads.values() if f.means.get("speed_err_rms") is not None]
    switch = [f.means["switch_ok"] for f in roads.values() if f.means.get("switch_ok") is not None]
    worse = [v for f in roads.values() for v in f.ratios.values() if v is not None]
    return {"speed": (max(speed) - SPEED_BOUND_M_S) if speed else 0.0,
            "switch": (SWITCH_BOUND - min(switch)) if switch else 0.0,
            "no_worse": (max(worse) - NO_WORSE_BOUND) if worse else 0.0}


# Penalty per unit of violation, added to the damping objective while the tuner searches:
# Optuna's constrained multi-objective TPE alone found no feasible trial in 190 of 200 on the
# train suite (32 parameters); with these it does (see the tune report).
PENALTY = {"speed": 20.0, "switch": 5.0, "no_worse": 2.0}


def penalized(damping: float, cons: dict[str, float]) -> float:
    """The damping objective plus the penalties of the violated constraints."""
    return damping + sum(PENALTY[name] * max(0.0, value) for name, value in cons.items())


def combined_score(f: ClassFigures) -> float | None:
    """One number per road to rank controllers by: the mean damping ratio against no control
    plus the speed error in units of its bound (0.05 m/s); lower is better."""
    ratios = [v for v in f.ratios.values() if v is not None]
    speed = f.means.get("speed_err_rms")
    if not ratios or speed is None:
        return None
    return float(np.mean(ratios)) + speed / SPEED_BOUND_M_S


def target_rows(figs: dict[str, ClassFigures], fixed: dict[str, dict[str, ClassFigures]] | None = None,
                damping_roads: Sequence[str] = ("dry", "wet")) -> list[dict]:
    """The issue's targets, one row each: what, road, measured, bound, met."""
    rows = []

    def row(what: str, road: str, measured: float | None, bound: float, upper: bool = True) -> None:
        met = None if measured is None else (measured <= bound if upper else measured >= bound)
        rows.append({"target": what, "road": road, "measured": measured, "bound": bound, "met": met})

    for road in damping_roads:
        if road in figs:
            for name in DAMPING:
                row(f"{name} <= 0.5 x no control", road, figs[road].ratios.get(name), HALF)
    for road, f in figs.items():
        if road == CHANGE:
            continue
        for name in DAMPING:
            row(f"{name} <= 1.05 x no control", road, f.ratios.get(name), NO_WORSE_BOUND)
        row("speed_err_rms <= 0.05 m/s", road, f.means.get("speed_err_rms"), SPEED_BOUND_M_S)
        row("switch_ok >= 0.95", road, f.means.get("switch_ok"), SWITCH_BOUND, upper=False)
        if fixed:
            mine = combined_score(f)
            others = {name: combined_score(ff[road]) for name, ff in fixed.items() if road in ff}
            best_other = min((v for v in others.values() if v is not None), default=None)
            margin = None if mine is None or best_other is None else best_other - mine
            rows.append({"target": "combined score better than every fixed controller", "road": road,
                         "measured": mine, "bound": best_other, "met": None if margin is None else margin > 0,
                         "fixed": others})
    return rows


def figures_json(figs: dict[str, ClassFigures]) -> dict:
    return {cls: {"windows": f.segments, "means": f.means, "ratios_vs_none": f.ratios,
                  "combined_score": combined_score(f)} for cls, f in figs.items()}
