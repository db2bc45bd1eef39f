"""The figures people compare with the paper: Figs. 3, 6, 7 and 8."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from plant_sim.trace import Trace  # noqa: E402
from antishuffle.config.physics import Road  # noqa: E402
from ecu.regimes import Regime  # noqa: E402

_STYLE = {"none": dict(color="tab:blue", lw=1.4, label="w/o control"),
          "alqt": dict(color="tab:green", lw=1.4, ls="--", label="ALQT")}
_FIXED_COLORS = ["tab:red", "black", "tab:purple", "tab:brown"]


def _style(controller: str, index: int) -> dict:
    if controller in _STYLE:
        return _STYLE[controller]
    return dict(color=_FIXED_COLORS[index % len(_FIXED_COLORS)], lw=1.1, ls=":",
                label=controller.upper().replace("FLQT-", "FLQT "))


def _road_changes(ax, trace: Trace) -> None:
    changes = np.flatnonzero(np.diff(trace.road_index)) + 1
    for c in changes:
        ax.axvline(trace.t_s[c], color="0.6", ls="--", lw=0.8)


def _label_roads(ax, trace: Trace, roads: dict[str, Road]) -> None:
    idx = trace.road_index
    starts = np.concatenate([[0], np.flatnonzero(np.diff(idx)) + 1])
    for s in starts:
        ax.text(trace.t_s[s] + 0.05, 0.97, roads[trace.road_ids[idx[s]]].name, transform=ax.get_xaxis_transform(),
                va="top", fontsize=8, color="0.3")


def plot_comparison(traces: list[Trace], roads: dict[str, Road], out_dir: Path) -> list[Path]:
    """Figs. 6-7: effective engine torque, acceleration, engine and wheel speed, all controllers."""
    out_dir.mkdir(parents=True, exist_ok=True)
    panels = [
        ("fig6a_torque.png", "engine_torque_nm", "Effective engine torque [Nm]", 1.0),
        ("fig6b_acceleration.png", "accel_m_s2", "Longitudinal acceleration [m/s²]", 1.0),
        ("fig7a_engine_speed.png", "engine_speed_rad_s", "Engine speed [rpm]", 60.0 / (2 * np.pi)),
        ("fig7b_wheel_speed.png", "wheel_speed_rad_s", "Driving wheel speed [rad/s]", 1.0),
    ]
    written = []
    for filename, column, ylabel, scale in panels:
        fig, ax = plt.subplots(figsize=(10, 4))
        for index, trace in enumerate(traces):
            ax.plot(trace.t_s, getattr(trace, column) * scale, **_style(trace.controller, index))
        if column == "wheel_speed_rad_s":
            ax.plot(traces[0].t_s, traces[0].ref_wheel_speed_rad_s, color="0.5", lw=0.8, label="rigid reference")
        _road_changes(ax, traces[0])
        _label_roads(ax, traces[0], roads)
        ax.set_xlabel("Time [s]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
        fig.tight_layout()
        path = out_dir / filename
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def plot_slope_estimate(trace: Trace, regimes: tuple[Regime, ...], roads: dict[str, Road], out_dir: Path) -> Path:
    """Fig. 8: estimated vs true friction slope, with the Table I thresholds."""
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(trace.t_s, trace.demand_torque_nm / 4.0, color="tab:blue", lw=1.0, label="demand torque / 4 [Nm]")
    ax.plot(trace.ecu_t_s, trace.ecu_true_slope, color="black", lw=1.4, label="true slope d\u03bc/ds")
    ax.plot(trace.ecu_t_s, trace.ecu_slope_estimate, color="tab:red", lw=1.2, ls="--", label=f"estimated ({trace.controller})")
    for regime in regimes:
        ax.axhline(regime.min_slope, color="0.5", lw=0.7, ls=":")
        ax.text(trace.t_s[-1], regime.min_slope, f" {regime.name} \u2265 {regime.min_slope:g}", fontsize=7,
                va="bottom", ha="right", color="0.4")
    _road_changes(ax, trace)
    _label_roads(ax, trace, roads)
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("Slope of friction-slip curve")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = out_dir / "fig8_slope_estimate.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_friction_curves(roads: dict[str, Road], out_dir: Path) -> Path:
    """Fig. 3: friction coefficient vs slip ratio of every road."""
    slip = np.linspace(0.0, 1.0, 400)
    fig, ax = plt.subplots(figsize=(6, 4))
    for road in roads.values():
        ax.plot(slip, [road.tyre.friction(s) for s in slip], label=road.name)
    ax.set_xlabel("Slip ratio")
    ax.set_ylabel("Friction coefficient")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = out_dir / "fig3_friction_curves.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
