"""The README's "Output envelope" figures are those of docs/measured/command-envelope.json, the
run of ``python -m antishuffle.apps.bench.command_envelope`` that CI repeats (--compare) and
checks (--check); the limits it was measured with are the shipped ones."""

from __future__ import annotations

import json
from pathlib import Path

from antishuffle.resources import config_file
from ecu.config import load_ecu_settings
from ecu.envelope import TorqueEnvelope

REPO = Path(__file__).resolve().parents[1]
MEASURED = json.loads((REPO / "docs" / "measured" / "command-envelope.json").read_text())


def _section() -> str:
    text = (REPO / "README.md").read_text()
    start = text.index("## Output envelope")
    return text[start:text.index("\n## ", start + 1)]


def test_the_measured_run_used_the_shipped_limits_and_passed_its_checks(settings):
    measured = MEASURED["configs"]["config/ecu.toml"]
    envelope = TorqueEnvelope.of(load_ecu_settings(config_file("ecu.toml")).envelope)
    assert (measured["max_abs_nm"], measured["max_rate_nm_s"]) == (envelope.max_abs_nm, envelope.max_rate_nm_s)
    assert measured["ramp_out_from_full_scale_s"] == envelope.max_abs_nm / envelope.ramp_out_rate_nm_s
    assert all(measured["checks"].values()), measured["checks"]


def test_the_readme_quotes_the_measured_figures():
    c = MEASURED["configs"]["config/ecu.toml"]
    section = _section()
    a, r = c["lifted"]["abs_nm"], c["lifted"]["rate_nm_s"]
    candidates = {(x["max_abs_nm"], x["max_rate_nm_s"]): x["unclipped_share"] for x in c["candidates"]}
    expected = [
        f"`max_abs_nm = {c['max_abs_nm']:g}`", f"`max_rate_nm_s = {c['max_rate_nm_s']:g}`",
        f"({c['max_step_nm']:g} Nm per 20 ms", f"{c['ramp_out_rate_nm_s']:.0f} Nm/s ({c['ramp_out_rate_nm_s'] * 0.02:.1f} Nm a cycle)",
        f"{c['ramp_out_from_full_scale_s'] * 1e3:.0f} ms from full scale",
        f"{MEASURED['scenarios'] - 1} generated scenarios", f"{c['lifted']['cycles']} cycles:",
        f"| {a['p50']:.1f} | {a['p99']:.1f} | {a['p99_9']:.1f} | {a['max']:.1f} |",
        f"| {r['p50']:.0f} | {r['p99']:.0f} | {r['p99_9']:.0f} | {r['max']:.0f} |",
        f"{c['with_limits']['clipped']} of {c['with_limits']['cycles']} cycles at a limit "
        f"({100 * c['with_limits']['unclipped_share']:.3f} % unclipped)",
        f"uses {100 * c['paper_share_of_limit']['abs']:.0f} % of\n`max_abs_nm` and {100 * c['paper_share_of_limit']['rate']:.0f} %",
        f"{MEASURED['full_scale_nm']:g} Nm, {c['faulty']['lifted']['time_to_peak_s']:.2f} s into `paper`",
        f"held at {c['faulty']['configured']['peak_abs_nm']:g} Nm",
    ] + [f"| {abs_nm:g} | {rate:g} | {100 * candidates[(abs_nm, rate)]:.3f} % |"
         for abs_nm, rate in ((40.0, 2000.0), (45.0, 2500.0), (50.0, 2000.0), (50.0, 3000.0), (60.0, 4000.0))]
    missing = [text for text in expected if text not in section]
    assert not missing, missing
