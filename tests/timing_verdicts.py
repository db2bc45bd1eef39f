"""Timing figures in tests: each one checked against its requirement, and, where the bound
depends on the machine, against a bound derived from a baseline measured in the same run.

    check_timing("plant ESC_WheelSpeedFront p99 |period - 20 ms|", 3.1, unit="ms",
                 requirement=6.0, baseline=Baseline("wake-up lateness p99", 2.4, "ms"),
                 derived=6.0 + 2 * 2.4)

* within the requirement: met;
* above it but within the derived bound: **excused**, visibly: the figure, the requirement,
  the bound and the measured baseline are printed in the test session's summary (and written
  to ``$ANTISHUFFLE_TEST_ARTIFACTS/timing-verdicts.json``);
* above the derived bound: the test fails with the same figures. A real regression still
  fails on a loaded machine; only how much the load itself explains is excused.

Where the baseline explains whole samples rather than a margin (a machine stall the same
run measured displaces the periods around it), ``remainder`` is the figure recomputed
without those samples: the derived bound then applies to it, and both values are printed.

Functional checks (counts, answers, E2E, the envelope, metrics in lockstep) never go through
here: they are plain asserts.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

VERDICTS: list[dict] = []


@dataclasses.dataclass(frozen=True)
class Baseline:
    """What the machine itself did in the same run (e.g. how late a bare 20 ms sleeper woke
    up, or how much slower the VM guest ran a reference loop than the host)."""

    what: str
    value: float
    unit: str

    def __str__(self) -> str:
        return f"{self.what} {self.value:.3g} {self.unit}"


def check_timing(figure: str, value: float | None, *, unit: str, requirement: float,
                 baseline: Baseline | None = None, derived: float | None = None,
                 remainder: tuple[str, float] | None = None, higher_is_better: bool = False) -> str:
    """Check one timing figure (see the module doc); returns "met" or "excused".
    ``remainder``: (what was left out, the figure without it), held to ``derived``."""
    __tracebackhide__ = True
    if value is None:
        pytest.fail(f"timing figure {figure}: not measured")

    def within(bound: float, figure_value: float = value) -> bool:
        return figure_value >= bound if higher_is_better else figure_value <= bound

    cmp = ">=" if higher_is_better else "<="
    record = {"figure": figure, "value": value, "unit": unit, "requirement": f"{cmp} {requirement:g}",
              "derived_bound": None if derived is None else f"{cmp} {derived:.3g}",
              "baseline": None if baseline is None else str(baseline),
              "remainder": None if remainder is None else f"{remainder[1]:.3g} {unit} {remainder[0]}"}
    excusable = value if remainder is None else remainder[1]
    if within(requirement):
        record["verdict"] = "met"
    elif derived is not None and within(derived, excusable):
        record["verdict"] = "excused"
    else:
        record["verdict"] = "failed"
    VERDICTS.append(record)
    if record["verdict"] == "failed":
        reason = "" if derived is None else (f"; bound derived from the same run {cmp} {derived:.3g} {unit} "
                                              f"({baseline})")
        if remainder is not None:
            reason += f"; {record['remainder']}"
        pytest.fail(f"timing figure {figure} = {value:.3g} {unit}: required {cmp} {requirement:g} {unit}{reason}")
    return record["verdict"]


def summary_lines() -> list[str]:
    if not VERDICTS:
        return []
    lines = []
    for r in VERDICTS:
        extra = "" if r["verdict"] == "met" else f", bound {r['derived_bound']} from {r['baseline']}"
        if r.get("remainder") and r["verdict"] != "met":
            extra += f"; held to it: {r['remainder']}"
        lines.append(f"{r['verdict'].upper():8s} {r['figure']} = {r['value']:.3g} {r['unit']} "
                     f"(required {r['requirement']}{extra})")
    artifacts = os.environ.get("ANTISHUFFLE_TEST_ARTIFACTS")
    if artifacts:
        Path(artifacts).mkdir(parents=True, exist_ok=True)
        (Path(artifacts) / "timing-verdicts.json").write_text(json.dumps(VERDICTS, indent=2) + "\n")
    return lines
