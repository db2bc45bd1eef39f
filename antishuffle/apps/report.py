"""Metrics as a table on screen and as JSON (the schema of ``simulate --json``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from antishuffle.apps.metrics import METRIC_NAMES, METRIC_UNITS
from antishuffle.bus.contract import STATUS_MESSAGE, cycle_time_s
from antishuffle.bus.dbc import load_database

# (header, format) per metric, for the screen table
_COLUMNS = {
    "shuffle_rms": ("shuffle_rms", "{:.3f}"),
    "residual_rms": ("residual_rms", "{:.3f}"),
    "shuffle_vs_rigid_rms": ("shuffle_vs_rigid_rms", "{:.3f}"),
    "residual_vs_rigid_rms": ("residual_vs_rigid_rms", "{:.4f}"),
    "overshoot": ("overshoot", "{:.3f}"),
    "speed_err_rms": ("speed_err_rms", "{:.4f}"),
    "wheel_err_rms": ("wheel_err_rms", "{:.3f}"),
    "t90": ("t90", "{:.3f}"),
    "slope_mae": ("slope_mae", "{:.2f}"),
    "switch_ok": ("switch_ok", "{:.2f}"),
}


def run_result(controller: str, scenario: str, segments: dict) -> dict:
    """One run as JSON: ``{"controller", "scenario", "segments": {road: {metric: value}}}``."""
    return {"controller": controller, "scenario": scenario, "segments": segments}


def format_table(results: list[dict], note: str = "") -> str:
    """A fixed-width comparison table: one row per controller and road segment, the unit of
    each metric under its name (docs/metrics.md), then ``note`` (where the columns come from)."""
    headers = ["controller", "road"] + [_COLUMNS[name][0] for name in METRIC_NAMES]
    units = ["", ""] + [METRIC_UNITS.get(name, "") for name in METRIC_NAMES]
    rows = []
    for result in results:
        for road, metrics in result["segments"].items():
            cells = [result["controller"], road]
            for name in METRIC_NAMES:
                value = metrics.get(name)
                cells.append("-" if value is None or not math.isfinite(value) else _COLUMNS[name][1].format(value))
            rows.append(cells)
    widths = [max(len(str(c)) for c in column) for column in zip(headers, units, *rows)]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    header = line(headers)
    out = [header, line(units), "-" * len(header), *(line(cells) for cells in rows)]
    return "\n".join(out + ([note] if note else []))


def coverage_lines(notes_by_controller: dict[str, list[str]]) -> list[str]:
    """``note: ...`` lines of ``metrics.coverage_notes`` per controller; once when every
    controller's run has the same."""
    distinct = {tuple(notes) for notes in notes_by_controller.values()}
    if len(distinct) == 1:
        return [f"note: {note}" for note in next(iter(distinct))]
    return [f"note: {controller}: {note}" for controller, notes in notes_by_controller.items() for note in notes]


def bus_run_note(ecu_period_s: float) -> str:
    """Where a bus run's columns come from: the estimator's two from the frames the plant
    receives (``ASC_Status`` at its DBC cycle time), the others from the plant's own state."""
    status_ms = cycle_time_s(load_database(), STATUS_MESSAGE) * 1000.0
    return (f"slope_mae, switch_ok: from {STATUS_MESSAGE} (SlopeEstimate, RoadClass) as the plant receives it, every "
            f"{status_ms:g} ms\n(offline, `simulate`: every {ecu_period_s * 1000:g} ms ECU step); the other columns: "
            f"the plant's own state at every plant step.")


def write_json(path: Path, payload: dict | list) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
