"""Metrics as a table on screen and as JSON (the schema of ``simulate --json``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from antishuffle.apps.metrics import METRIC_NAMES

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


def format_table(results: list[dict]) -> str:
    """A fixed-width comparison table: one row per controller and road segment."""
    headers = ["controller", "road"] + [_COLUMNS[name][0] for name in METRIC_NAMES]
    rows = []
    for result in results:
        for road, metrics in result["segments"].items():
            cells = [result["controller"], road]
            for name in METRIC_NAMES:
                value = metrics.get(name)
                cells.append("-" if value is None or not math.isfinite(value) else _COLUMNS[name][1].format(value))
            rows.append(cells)
    widths = [max(len(str(c)) for c in column) for column in zip(headers, *rows)]
    line = "  ".join(h.ljust(w) if i < 2 else h.rjust(w) for i, (h, w) in enumerate(zip(headers, widths)))
    out = [line, "-" * len(line)]
    for cells in rows:
        out.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))))
    return "\n".join(out)


def write_json(path: Path, payload: dict | list) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")
