"""The figures people compare with the paper: Figs. 3, 6, 7 and 8.

Figs. 6-7 (one figure per quantity): the whole run on top, below it one zoomed window per
road around its tip-in ([tip-in - 0.2 s, tip-in + 1.8 s], the metrics' window plus a little
lead), where the ~1 s of shuffle is visible.  Every controller has its own colour *and* line
style; the legend sits outside the axes; every axis is labelled with its unit and carries
one unit only (Fig. 8 puts the demand torque on its own axes, not on the slope's).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from antishuffle.config.physics import Road  # noqa: E402
from antishuffle.apps.metrics import WINDOW_S, segment_bounds  # noqa: E402
from plant_sim.trace import Trace  # noqa: E402
from ecu.regimes import Regime  # noqa: E402

LEAD_S = 0.2          # a zoom window starts this long before its tip-in
DPI = 110

# controller -> line style; FLQT sets follow in the order they come
_STYLE = {"none": dict(color="tab:blue", ls="-", lw=1.4, label="w/o control", zorder=3),
          "alqt": dict(color="tab:green", ls=(0, (7, 2)), lw=2.2, label="ALQT", zorder=5)}
_FIXED = [dict(color="tab:red", ls="--", lw=1.5), dict(color="tab:purple", ls="-.", lw=1.5),
          dict(color="tab:brown", ls=(0, (1, 1.2)), lw=1.8), dict(color="tab:orange", ls=(0, (5, 1, 1, 1)), lw=1.5)]
_REFERENCE = dict(color="0.45", ls=(0, (3, 2)), lw=1.0, label="rigid reference", zorder=2)


def controller_style(controller: str, index: int) -> dict:
    """Colour, line style and width of ``controller`` (``index``: its place among the fixed ones)."""
    if controller in _STYLE:
        return _STYLE[controller]
    fixed = _FIXED[index % len(_FIXED)]
    return dict(fixed, zorder=4, label=controller.upper().replace("FLQT-", "FLQT "))


def _fixed_index(traces: list[Trace]) -> dict[str, int]:
    fixed = [t.controller for t in traces if t.controller not in _STYLE]
    return {name: i for i, name in enumerate(fixed)}


def _road_changes(ax, trace: Trace) -> None:
    for c in np.flatnonzero(np.diff(trace.road_index)) + 1:
        ax.axvline(trace.t_s[c], color="0.6", ls=":", lw=0.9, zorder=1)


def _label_roads(ax, trace: Trace, roads: dict[str, Road]) -> None:
    idx = trace.road_index
    for s in np.concatenate([[0], np.flatnonzero(np.diff(idx)) + 1]):
        ax.text(trace.t_s[s] + 0.05, 1.01, roads[trace.road_ids[idx[s]]].name, transform=ax.get_xaxis_transform(),
                va="bottom", fontsize=8, color="0.3")


def tip_in_windows(trace: Trace, roads: dict[str, Road]) -> list[tuple[str, float, float, float]]:
    """(road name, tip-in, window start, window end) of the first tip-in of every road segment."""
    windows = []
    for key, start, end in segment_bounds(trace):
        tips = [tip for tip in trace.tip_ins_s if start <= tip < end]
        if tips:
            road = key if key in roads else key.rsplit("-", 1)[0]
            windows.append((roads[road].name if road in roads else road, tips[0],
                            max(float(trace.t_s[0]), tips[0] - LEAD_S), tips[0] + WINDOW_S))
    return windows


def comparison_figure(traces: list[Trace], roads: dict[str, Road], column: str, ylabel: str, scale: float,
                       reference: str | None = None):
    windows = tip_in_windows(traces[0], roads)
    n = max(1, len(windows))
    fig = plt.figure(figsize=(4.2 * n + 2.2, 7.0))
    grid = fig.add_gridspec(2, n, height_ratios=(1.0, 1.15), hspace=0.42, wspace=0.28,
                            left=0.07, right=0.83, top=0.93, bottom=0.08)
    full = fig.add_subplot(grid[0, :])
    zooms = [fig.add_subplot(grid[1, i]) for i in range(len(windows))]
    fixed = _fixed_index(traces)
    for ax in [full, *zooms]:
        for trace in traces:
            ax.plot(trace.t_s, getattr(trace, column) * scale, **controller_style(trace.controller, fixed.get(trace.controller, 0)))
        if reference is not None:
            ax.plot(traces[0].t_s, getattr(traces[0], reference) * scale, **_REFERENCE)
        ax.grid(alpha=0.3)
        ax.set_xlabel("Time [s]")
        ax.set_ylabel(ylabel)
    _road_changes(full, traces[0])
    _label_roads(full, traces[0], roads)
    full.set_xlim(traces[0].t_s[0], traces[0].t_s[-1])
    t = traces[0].t_s
    for ax, (name, tip, lo, hi) in zip(zooms, windows):
        inside = (t >= lo) & (t <= hi)
        values = np.concatenate([getattr(tr, column)[inside] * scale for tr in traces])
        values = values[np.isfinite(values)]
        ax.set_xlim(lo, hi)
        if values.size:
            pad = 0.06 * max(float(np.ptp(values)), 1e-9)
            ax.set_ylim(values.min() - pad, values.max() + pad)
        ax.axvline(tip, color="0.3", ls=":", lw=0.9)
        ax.set_title(f"{name}: tip-in at {tip:.2f} s", fontsize=9)
        full.axvspan(lo, hi, color="0.85", alpha=0.5, zorder=0, lw=0)
    handles, labels = full.get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper left", bbox_to_anchor=(0.845, 0.93), fontsize=9, frameon=False,
               title="controller", title_fontsize=9)
    full.set_title("whole run (grey: the tip-in windows zoomed below)", fontsize=9, loc="right", color="0.3", pad=16)
    return fig


# Figs. 6-7: file, trace column, axis label with its unit, scale to that unit, reference column
COMPARISON_PANELS = (
    ("fig6a_torque.png", "engine_torque_nm", "Effective engine torque [N m]", 1.0, None),
    ("fig6b_acceleration.png", "accel_m_s2", "Longitudinal acceleration [m/s²]", 1.0, None),
    ("fig7a_engine_speed.png", "engine_speed_rad_s", "Engine speed [rpm]", 60.0 / (2 * np.pi), None),
    ("fig7b_wheel_speed.png", "wheel_speed_rad_s", "Driving-wheel speed [rad/s]", 1.0, "ref_wheel_speed_rad_s"),
)


def plot_comparison(traces: list[Trace], roads: dict[str, Road], out_dir: Path) -> list[Path]:
    """Figs. 6-7: effective engine torque, acceleration, engine and wheel speed, all controllers."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for filename, column, ylabel, scale, reference in COMPARISON_PANELS:
        fig = comparison_figure(traces, roads, column, ylabel, scale, reference)
        path = out_dir / filename
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        written.append(path)
    return written


def plot_slope_estimate(trace: Trace, regimes: tuple[Regime, ...], roads: dict[str, Road], out_dir: Path) -> Path:
    """Fig. 8 (``slope_figure``) as a PNG."""
    fig = slope_figure(trace, regimes, roads)
    path = out_dir / "fig8_slope_estimate.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def slope_figure(trace: Trace, regimes: tuple[Regime, ...], roads: dict[str, Road]):
    """Fig. 8: estimated vs true friction slope with the Table I thresholds; the demand torque
    on its own axes below (one unit per axis)."""
    fig, (ax, torque) = plt.subplots(2, 1, figsize=(12.5, 6.2), sharex=True, gridspec_kw=dict(height_ratios=(2.2, 1.0)))
    fig.subplots_adjust(left=0.07, right=0.72, top=0.93, bottom=0.09, hspace=0.12)
    ax.plot(trace.ecu_t_s, trace.ecu_true_slope, color="black", lw=1.6, ls="-", label="true slope dμ/ds")
    ax.plot(trace.ecu_t_s, trace.ecu_slope_estimate, color="tab:red", lw=1.5, ls="--",
            label=f"RLS estimate ({trace.controller.upper()})")
    for regime in regimes:
        ax.axhline(regime.min_slope, color="0.5", lw=0.8, ls=":")
        ax.annotate(f"{regime.name} ≥ {regime.min_slope:g}", (1.0, regime.min_slope), xycoords=("axes fraction", "data"),
                    xytext=(4, 0), textcoords="offset points", fontsize=8, va="center", color="0.35")
    _road_changes(ax, trace)
    _label_roads(ax, trace, roads)
    ax.set_ylabel("Friction-curve slope dμ/ds [1]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    torque.plot(trace.t_s, trace.demand_torque_nm, color="tab:blue", lw=1.3, label="driver demand torque")
    _road_changes(torque, trace)
    torque.set_ylabel("Torque [N m]")
    torque.set_xlabel("Time [s]")
    torque.grid(alpha=0.3)
    torque.set_xlim(trace.t_s[0], trace.t_s[-1])
    handles = ax.get_legend_handles_labels()[0] + torque.get_legend_handles_labels()[0]
    labels = ax.get_legend_handles_labels()[1] + torque.get_legend_handles_labels()[1]
    handles.append(plt.Line2D([], [], color="0.5", lw=0.8, ls=":"))
    labels.append("Table I thresholds")
    fig.legend(handles, labels, loc="upper left", bbox_to_anchor=(0.80, 0.93), fontsize=9, frameon=False)
    return fig


def plot_friction_curves(roads: dict[str, Road], out_dir: Path) -> Path:
    """Fig. 3: friction coefficient vs slip ratio of every road."""
    slip = np.linspace(0.0, 1.0, 400)
    fig, ax = plt.subplots(figsize=(7.5, 4))
    fig.subplots_adjust(left=0.1, right=0.72, bottom=0.13, top=0.95)
    for index, road in enumerate(roads.values()):
        style = _FIXED[index % len(_FIXED)]
        ax.plot(slip, [road.tyre.friction(s) for s in slip], label=road.name, **style)
    ax.set_xlabel("Slip ratio [1]")
    ax.set_ylabel("Friction coefficient μ [1]")
    ax.set_xlim(0, 1)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    fig.legend(loc="upper left", bbox_to_anchor=(0.735, 0.95), fontsize=9, frameon=False, title="road")
    path = out_dir / "fig3_friction_curves.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
