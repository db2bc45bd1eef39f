"""The committed envelope study (docs/measured/command-envelope.json, whose numbers the README
quotes through docs/readme-figures.toml and whose re-run must reproduce them) was measured with
the shipped limits, and they passed its acceptance there: >= 99.9 % of a healthy ALQT's cycles
unclipped, a ramp-out of >= 100 ms from full scale, >= 60 % of both limits used by the paper
run, the faulty controller held."""

from __future__ import annotations

import json
from pathlib import Path

from antishuffle.resources import config_file
from ecu.config import load_ecu_settings
from ecu.envelope import TorqueEnvelope

REPO = Path(__file__).resolve().parents[1]
MEASURED = json.loads((REPO / "docs" / "measured" / "command-envelope.json").read_text())


def test_the_measured_run_used_the_shipped_limits_and_passed_its_checks():
    [measured] = [c for c in MEASURED["configs"] if c["name"] == "config/ecu.toml"]
    envelope = TorqueEnvelope.of(load_ecu_settings(config_file("ecu.toml")).envelope)
    assert (measured["max_abs_nm"], measured["max_rate_nm_s"]) == (envelope.max_abs_nm, envelope.max_rate_nm_s)
    assert measured["ramp_out_from_full_scale_s"] == envelope.max_abs_nm / envelope.ramp_out_rate_nm_s
    assert measured["checks"] and all(measured["checks"].values()), measured["checks"]
