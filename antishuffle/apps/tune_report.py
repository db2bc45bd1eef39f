"""The tune's report: ``DIR/report.json`` and its figures.

After the search the tuned set (the trial ``Tuner.best_trial`` picks), the base set (Table I)
and no control run on the tuning suite, on the held-out test suite (never run during the
search) and on ``paper``, with ``--report-seeds`` noise seeds (comparison.py).  The report
holds the study (trials, wall time, simulated seconds per wall second), the Pareto front of
the two objectives with every trial's constraints, the chosen trial, the figures per road
and the issue's targets for both sets on every suite, and the switch's delay after every
road change, per scenario.  Figures:

    pareto.png             damping vs torque use of every trial; the feasible front; Table I; the choice
    roads-<suite>.png      per road: the three damping ratios and the speed error, tuned vs Table I vs none
    switch-delays.png      the delay after each road change, tuned vs Table I, per suite
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import matplotlib
import numpy as np
from optuna.trial import TrialState

from antishuffle.apps.comparison import compare
from antishuffle.apps.scoring import CONSTRAINTS, DAMPING
from antishuffle.apps.suites import load_suite
from plant_sim.scenario import load_scenario

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt  # noqa: E402

BASE_LABEL = "table-I"
TUNED_LABEL = "tuned"


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats in both coordinates (minimization)."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best_second = [], math.inf
    for i in order:
        if points[i][1] < best_second:
            front.append(i)
            best_second = points[i][1]
    return front


def study_summary(tuner, best) -> dict:
    trials = tuner.study.get_trials(deepcopy=False)
    done = tuner.evaluated()
    invalid = sum(t.state == TrialState.COMPLETE for t in trials) - len(done)
    rows = []
    for t in done:
        cons = dict(zip(CONSTRAINTS, t.user_attrs.get("constraints", [])))
        rows.append({"trial": t.number, "damping": t.user_attrs.get("damping", t.values[0]),
                     "objective": t.values[0], "torque_rms_nm": t.user_attrs.get("torque_rms_nm", t.values[-1]),
                     "constraints": cons, "feasible": bool(cons) and max(cons.values()) <= 0.0})
    feasible = [r for r in rows if r["feasible"]]
    front = [feasible[i]["trial"] for i in pareto_front([(r["damping"], r["torque_rms_nm"]) for r in feasible])]
    # over every trial: what a lower damping or torque use costs in the constraints
    front_all = [rows[i]["trial"] for i in pareto_front([(r["damping"], r["torque_rms_nm"]) for r in rows])]
    figs = best.user_attrs.get("figures", {})
    return {
        "name": tuner.args.study, "storage": tuner.storage_text, "suite": tuner.suite.config.name,
        "seeds": tuner.args.seeds, "trials": {"complete": len(done), "total": len(trials),
                                              "failed": sum(t.state == TrialState.FAIL for t in trials),
                                              "invalid_points": invalid},
        "wall_s_this_run": tuner.wall_s, "simulated_s_this_run": tuner.simulated_s,
        "load_average_at_report": list(os.getloadavg()),
        "sim_s_per_s_this_run": tuner.simulated_s / tuner.wall_s if tuner.wall_s > 0 else None,
        "chosen": {"trial": best.number, "damping": best.user_attrs.get("damping", best.values[0]),
                   "torque_rms_nm": best.user_attrs.get("torque_rms_nm", best.values[-1]),
                   "constraints": dict(zip(CONSTRAINTS, best.user_attrs.get("constraints", []))),
                   "params": dict(best.params), "train_figures": figs},
        "base_trial": next((r for r in rows if r["trial"] == min(t.number for t in done)), None),
        "pareto_front": [r for r in rows if r["trial"] in front],
        "pareto_front_all_trials": [r for r in rows if r["trial"] in front_all],
        "trials_table": rows,
    }


def write_report(tuner, engine, best) -> list[Path]:
    out = tuner.args.out
    configs = {BASE_LABEL: tuner.space.base, TUNED_LABEL: tuner.space.settings(dict(best.params))}
    suites = {tuner.suite.config.name: tuner.scenarios}
    if tuner.args.test_suite:
        test = load_suite(tuner.args.test_suite)
        suites[test.config.name] = [load_scenario(p) for p in test.scenario_paths()]
    suites["paper"] = [load_scenario("paper")]
    print(f"report: tuned vs {BASE_LABEL} vs none on {', '.join(suites)} with {tuner.args.report_seeds} seeds", flush=True)
    evaluation = compare(engine, configs, suites, tuner.args.report_seeds)
    report = {"study": study_summary(tuner, best), "evaluation": evaluation,
              "tuned_config": str(out / "ecu-tuned.toml")}
    path = out / "report.json"
    path.write_text(json.dumps(report, indent=1, allow_nan=False, default=_jsonable) + "\n")
    summary = out / "summary.json"
    summary.write_text(json.dumps(summary_json(report, tuner.load_range), indent=1, allow_nan=False,
                                  default=_jsonable) + "\n")
    written = [path, summary, plot_pareto(report, out / "pareto.png")]
    for suite in suites:
        written.append(plot_roads(evaluation, suite, out / f"roads-{suite}.png"))
    written.append(plot_delays(evaluation, out / "switch-delays.png"))
    return written


def summary_json(report: dict, load_range: tuple[float, float] | None) -> dict:
    """The report without the per-run switch tables (what docs/tuning/tune-summary.json keeps):
    the study, and per suite and set the targets, the switch delays and the ALQT figures."""
    ev = report["evaluation"]
    return {
        "study": report["study"],
        "evaluation": {k: v for k, v in ev.items() if k != "suites"},
        "evaluation_suites": {suite: {label: {"targets": cfg.get("targets"),
                                              "switch_delays": cfg.get("switch", {}).get("delays"),
                                              "alqt": cfg["modes"].get("alqt", {}).get("figures")}
                                      for label, cfg in entry["configs"].items()}
                              for suite, entry in ev["suites"].items()},
        "load_average": None if load_range is None else f"{load_range[0]:.0f}-{load_range[1]:.0f}",
    }


def _jsonable(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


# -- figures ------------------------------------------------------------------------------------
def _figure(*size):
    return plt, plt.figure(figsize=size)


def plot_pareto(report: dict, path: Path) -> Path:
    plt, fig = _figure(8, 5.5)
    ax = fig.add_subplot(111)
    study = report["study"]
    rows = study["trials_table"]
    infeasible = [r for r in rows if not r["feasible"]]
    feasible = [r for r in rows if r["feasible"]]
    ax.scatter([r["torque_rms_nm"] for r in infeasible], [r["damping"] for r in infeasible], s=12, c="0.75",
               label=f"misses a constraint ({len(infeasible)})")
    ax.scatter([r["torque_rms_nm"] for r in feasible], [r["damping"] for r in feasible], s=16, c="tab:blue",
               label=f"meets every constraint ({len(feasible)})")
    front = sorted(study["pareto_front"], key=lambda r: r["torque_rms_nm"])
    if front:
        ax.step([r["torque_rms_nm"] for r in front], [r["damping"] for r in front], where="post", c="tab:blue",
                label="front of the feasible trials")
    every = sorted(study.get("pareto_front_all_trials", []), key=lambda r: r["torque_rms_nm"])
    if every:
        ax.step([r["torque_rms_nm"] for r in every], [r["damping"] for r in every], where="post", c="0.4", ls="--",
                lw=0.9, label="front of all trials (constraints missed)")
    base = study.get("base_trial")
    if base:
        ax.scatter([base["torque_rms_nm"]], [base["damping"]], marker="*", s=180, c="tab:orange",
                   label=f"Table I (trial {base['trial']})", zorder=5)
    chosen = study["chosen"]
    ax.scatter([chosen["torque_rms_nm"]], [chosen["damping"]], marker="o", s=120, facecolors="none",
               edgecolors="tab:red", linewidths=2, label=f"chosen (trial {chosen['trial']})", zorder=6)
    ax.axhline(0.5, ls=":", c="k", lw=0.8)
    ax.set_xlabel("torque use: RMS compensation [Nm]")
    ax.set_ylabel("damping objective: mean ratio against no control")
    ax.set_title(f"{study['trials']['complete']} trials on suite {study['suite']} ({study['seeds']} seeds)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_roads(evaluation: dict, suite: str, path: Path) -> Path:
    entry = evaluation["suites"][suite]
    sets = [(BASE_LABEL, "none", "none"), (BASE_LABEL, "alqt", "Table I"), (TUNED_LABEL, "alqt", "tuned")]
    roads = list(entry["configs"][BASE_LABEL]["modes"]["none"]["figures"])
    names = list(DAMPING) + ["speed_err_rms"]
    plt, fig = _figure(3.2 * len(names), 3.8)
    colors = {"none": "0.6", "Table I": "tab:orange", "tuned": "tab:blue"}
    for k, name in enumerate(names):
        ax = fig.add_subplot(1, len(names), k + 1)
        width = 0.8 / len(sets)
        for j, (label, mode, text) in enumerate(sets):
            figs = entry["configs"][label]["modes"].get(mode, {}).get("figures", {})
            if name == "speed_err_rms":
                values = [figs.get(r, {}).get("means", {}).get(name) for r in roads]
            else:
                values = [figs.get(r, {}).get("ratios_vs_none", {}).get(name) for r in roads]
            ax.bar(np.arange(len(roads)) + (j - 1) * width, [np.nan if v is None else v for v in values],
                   width, label=text, color=colors[text])
        bound = 0.05 if name == "speed_err_rms" else 0.5
        ax.axhline(bound, ls=":", c="k", lw=0.8)
        if name != "speed_err_rms":
            ax.axhline(1.05, ls="--", c="tab:red", lw=0.8)
        ax.set_xticks(np.arange(len(roads)), roads)
        ax.set_title(name + (" [m/s]" if name == "speed_err_rms" else " / none"), fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
        if k == 0:
            ax.legend(fontsize=8)
    fig.suptitle(f"suite {suite}: {entry['scenarios']} scenarios x {evaluation['seeds']} seeds "
                 f"(dotted: targets 0.5 x none / 0.05 m/s; dashed: 1.05 x none)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_delays(evaluation: dict, path: Path) -> Path:
    suites = list(evaluation["suites"])
    plt, fig = _figure(4.2 * len(suites), 3.6)
    for k, suite in enumerate(suites):
        ax = fig.add_subplot(1, len(suites), k + 1)
        delays = {}
        for label in (BASE_LABEL, TUNED_LABEL):
            runs = evaluation["suites"][suite]["configs"][label].get("switch", {}).get("runs", [])
            delays[label] = [c["delay_s"] for r in runs for c in r["changes"]]
        top = max((d for ds in delays.values() for d in ds if d is not None), default=0.0)
        bins = np.arange(0.0, top + 0.06, 0.04)
        for label, color in ((BASE_LABEL, "tab:orange"), (TUNED_LABEL, "tab:blue")):
            never = sum(d is None for d in delays[label])
            found = [d for d in delays[label] if d is not None]
            if found:
                ax.hist(found, bins=bins, alpha=0.55, color=color,
                        label=f"{label}: {len(delays[label])} changes, mean {np.mean(found):.2f} s, never {never}")
        ax.set_xlabel("delay after a road change [s]")
        ax.set_title(f"{suite}", fontsize=10)
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- the README's table ------------------------------------------------------------------------
def markdown_front(summary: dict, rows: int = 10) -> str:
    """The Pareto front (damping vs torque use) of a tune -- of the feasible trials, and of
    all trials where fewer than ``rows`` are feasible -- with every point's constraints,
    the chosen trial and the base set (Table I) for comparison."""
    chosen = summary["chosen"]["trial"]
    base = summary.get("base_trial") or {}
    front = summary["pareto_front"]
    if len(front) < rows:
        front = front + [r for r in summary.get("pareto_front_all_trials", [])
                         if r["trial"] not in {f["trial"] for f in front}]
    front = sorted(front, key=lambda r: r["torque_rms_nm"])
    if len(front) > rows:      # keep the ends and the chosen one, thin the middle evenly
        keep = {0, len(front) - 1} | {i for i, r in enumerate(front) if r["trial"] == chosen}
        step = (len(front) - 1) / (rows - 1)
        keep |= {round(k * step) for k in range(rows)}
        front = [r for i, r in enumerate(front) if i in keep]
    lines = ["| trial | damping objective | torque use [Nm RMS] | speed constraint | switch constraint | "
             "no-worse constraint | feasible | |", "|---|---|---|---|---|---|---|---|"]
    for r in front + ([base] if base and base["trial"] not in {f["trial"] for f in front} else []):
        c = r["constraints"]
        note = "chosen" if r["trial"] == chosen else ("Table I" if r["trial"] == base.get("trial") else "")
        lines.append(f"| {r['trial']} | {r['damping']:.3f} | {r['torque_rms_nm']:.2f} | {c['speed']:+.4f} | "
                     f"{c['switch']:+.4f} | {c['no_worse']:+.4f} | {'yes' if r['feasible'] else 'no'} | {note} |")
    return "\n".join(lines)
