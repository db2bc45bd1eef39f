"""The README's tuning figures: docs/tuning/comparison.json is a deterministic source of
docs/readme-figures.toml (tests/test_readme.py re-runs it); docs/tuning/tune-summary.json is
the full 200-trial tune's summary, too long for CI to re-run: here its chosen trial must be
the shipped config/tuned/ecu.toml."""

from __future__ import annotations

import json
from pathlib import Path

from antishuffle.apps.tune_space import SearchSpace
from antishuffle.resources import config_file
from antishuffle.config.loader import read_toml

REPO = Path(__file__).resolve().parents[2]
TUNING = REPO / "docs" / "tuning"


def test_the_tuned_config_is_the_tune_s_chosen_trial():
    summary = json.loads((TUNING / "tune-summary.json").read_text())["study"]
    space = SearchSpace(config_file("ecu.toml"))
    expected = space.config_data(summary["chosen"]["params"], config_file("tuned"))
    shipped = read_toml(config_file("tuned", "ecu.toml"))
    assert shipped == expected
