"""The README's tuning figures come from files this test re-creates or checks:

- docs/tuning/comparison.json (the tables tuned vs Table I vs none on `paper` and the test
  suite, and the targets) is what `antishuffle batch` writes with the arguments it records:
  run again here, every figure must come out the same;
- docs/tuning/tune-summary.json (the Pareto front, the tune's wall time) is the full
  200-trial tune's report, too long for CI: its chosen trial must be config/tuned/ecu.toml.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from antishuffle.apps.cli import main as cli_main
from antishuffle.apps.tune_space import SearchSpace
from antishuffle.resources import config_file
from antishuffle.config.loader import read_toml

REPO = Path(__file__).resolve().parents[2]
TUNING = REPO / "docs" / "tuning"


def _close(a, b, path="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))}"]
        return [p for k in a for p in _close(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} vs {len(b)} items"]
        return [p for i, (x, y) in enumerate(zip(a, b)) for p in _close(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, (int, float)):
        return [] if math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9) else [f"{path}: {a} vs {b}"]
    return [] if a == b else [f"{path}: {a!r} vs {b!r}"]


@pytest.mark.slow
def test_the_comparison_in_the_readme_is_what_batch_gives(tmp_path):
    committed = json.loads((TUNING / "comparison.json").read_text())
    r = committed["reproduce"]
    argv = ["batch", "--seeds", str(r["seeds"]), "--controllers", r["controllers"], "--no-progress",
            "--json", str(tmp_path / "again.json")]
    argv += [x for name in r["scenario"] for x in ("--scenario", name)]
    argv += [x for name in r["suite"] for x in ("--suite", name)]
    argv += [x for text in r["ecu_config"] for x in ("--ecu-config", str(REPO / text))]
    assert cli_main(argv) == 0
    again = json.loads((tmp_path / "again.json").read_text())
    problems = _close(again["suites"], committed["suites"])
    assert not problems, "docs/tuning/comparison.json is stale (re-run the batch of its 'reproduce'):\n" + \
        "\n".join(problems[:20])


def test_the_tuned_config_is_the_tune_s_chosen_trial():
    summary = json.loads((TUNING / "tune-summary.json").read_text())["study"]
    space = SearchSpace(config_file("ecu.toml"))
    expected = space.config_data(summary["chosen"]["params"], config_file("tuned"))
    shipped = read_toml(config_file("tuned", "ecu.toml"))
    assert shipped == expected
