"""The figures a controls engineer reads at a glance: a zoomed tip-in window per road beside
the whole run, legends outside the data, controllers told apart by colour and line style,
every axis with its unit and one unit per axis (Fig. 8 keeps torque off the slope's axis)."""

from __future__ import annotations

import re

import matplotlib.pyplot as plt
import pytest

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.plots import (
    COMPARISON_PANELS,
    comparison_figure,
    controller_style,
    plot_comparison,
    plot_friction_curves,
    plot_slope_estimate,
    slope_figure,
    tip_in_windows,
)
from plant_sim.scenario import load_scenario

UNIT = re.compile(r"\[[^\[\]]+\]$")


@pytest.fixture(scope="module")
def runs(settings):
    scenario = load_scenario("paper")
    traces = [run_closed_loop(scenario, settings, controller, seed=1) for controller in ("none", "flqt-dry", "alqt")]
    return scenario, traces


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _check_layout(fig):
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    assert fig.legends, "a figure legend"
    legend = fig.legends[0].get_window_extent(renderer)
    for ax in fig.axes:
        assert not _overlaps(legend, ax.get_window_extent(renderer)), "the legend sits on data"
        assert ax.get_legend() is None
        shown_x = ax.get_xlabel() or None    # a shared x axis is labelled once, on the bottom axes
        for label in (ax.get_ylabel(), shown_x):
            if label is not None:
                assert UNIT.search(label) and label.count("[") == 1, f"{label!r}: one unit in brackets"
    assert fig.axes[-1].get_xlabel() == "Time [s]" or "Slip" in fig.axes[-1].get_xlabel()


def test_comparison_figures_zoom_every_tip_in_beside_the_whole_run(runs):
    scenario, traces = runs
    windows = tip_in_windows(traces[0], scenario.roads)
    assert [name for name, *_ in windows] == ["dry asphalt", "wet asphalt", "cobble dry"]
    for _, column, ylabel, scale, reference in COMPARISON_PANELS:
        fig = comparison_figure(traces, scenario.roads, column, ylabel, scale, reference)
        try:
            _check_layout(fig)
            full, *zooms = fig.axes
            assert full.get_xlim()[1] - full.get_xlim()[0] == pytest.approx(scenario.duration_s, abs=0.01)
            assert len(zooms) == 3
            for ax, (name, tip, lo, hi) in zip(zooms, windows):
                assert ax.get_xlim() == pytest.approx((tip - 0.2, tip + 1.8))
                assert name in ax.get_title()
            styles = {(line.get_color(), str(line.get_linestyle()), line.get_linewidth())
                      for line in full.get_lines() if not line.get_label().startswith("_")}
            assert len(styles) == len({line.get_label() for line in full.get_lines()
                                       if not line.get_label().startswith("_")})
            fixed = [t.controller for t in traces if t.controller not in ("none", "alqt")]
            specs = [controller_style(t.controller, fixed.index(t.controller) if t.controller in fixed else 0)
                     for t in traces]
            assert len({str(spec["ls"]) for spec in specs}) == len({spec["color"] for spec in specs}) == len(traces), \
                "colour *and* style tell the controllers apart"
        finally:
            plt.close(fig)


def test_fig8_keeps_the_demand_torque_off_the_slopes_axis(runs, settings):
    scenario, traces = runs
    fig = slope_figure(traces[-1], settings.regimes, scenario.roads)
    try:
        _check_layout(fig)
        slope, torque = fig.axes
        assert slope.get_ylabel().endswith("[1]") and torque.get_ylabel() == "Torque [N m]"
        assert not any("torque" in line.get_label().lower() for line in slope.get_lines())
        assert [line.get_label() for line in torque.get_lines() if not line.get_label().startswith("_")] == [
            "driver demand torque"]
    finally:
        plt.close(fig)


def test_every_figure_is_written(runs, settings, tmp_path):
    scenario, traces = runs
    written = plot_comparison(traces, scenario.roads, tmp_path)
    written.append(plot_slope_estimate(traces[-1], settings.regimes, scenario.roads, tmp_path))
    written.append(plot_friction_curves(scenario.roads, tmp_path))
    assert sorted(p.name for p in written) == sorted(p.name for p in tmp_path.iterdir())
    assert all(p.stat().st_size > 20_000 for p in written)
