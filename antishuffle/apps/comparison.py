"""ECU configurations compared on scenario suites, on the Dask engine: what ``antishuffle
batch`` prints and writes, and what the tune report shows.

For every configuration (a label and its settings), every controller mode and every suite
(a name and its scenarios), each scenario runs with ``seeds`` noise seeds (the scenario's
own seed, then + 1000, + 2000, ...).  Per suite and configuration the result holds the
figures per road class (scoring.py) for each mode, the issue's targets for ALQT (damping,
no road worse, tracking, switch, and the combined score against the same configuration's
fixed controllers), the switch's delay after every road change, and the distribution of
the commands (|compensation| and its change per 20 ms cycle: the data the output envelope
is chosen from).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from antishuffle.apps import scoring
from antishuffle.apps.engine import COMMAND_BIN_NM, Job
from ecu.controller import available_modes

NONE = "none"
ADAPTIVE = "alqt"


def noise_seeds(scenario, count: int) -> list[int]:
    return [scenario.noise.seed + 1000 * j for j in range(count)]


def command_percentiles(counts: np.ndarray) -> dict:
    """p50 / p99 / p99.9 / max of a command histogram (upper bin edges, 0.25 Nm resolution)."""
    total = int(counts.sum())
    if total == 0:
        return {"n": 0}
    cum = np.cumsum(counts)

    def at(q: float) -> float:
        return float((int(np.searchsorted(cum, q * total, side="left")) + 1) * COMMAND_BIN_NM)

    top = int(np.flatnonzero(counts)[-1])
    return {"n": total, "p50": at(0.5), "p99": at(0.99), "p99.9": at(0.999), "max": float((top + 1) * COMMAND_BIN_NM)}


def switch_table(results: Sequence) -> list[dict]:
    """Per run: switch_ok over the run and every road change with the switch's delay."""
    return [{"scenario": r.scenario, "seed": r.seed, "switch_ok": r.switch_ok,
             "changes": [{"at_s": round(c.at_s, 3), "from": c.from_road, "to": c.to_road,
                          "during_tip_in": c.during_tip_in,
                          "delay_s": None if c.delay_s is None else round(c.delay_s, 3)} for c in r.changes]}
            for r in results]


def delay_summary(results: Sequence) -> dict:
    delays = [c.delay_s for r in results for c in r.changes]
    found = [d for d in delays if d is not None]
    return {"changes": len(delays), "never": len(delays) - len(found),
            "mean_s": float(np.mean(found)) if found else None,
            "p90_s": float(np.percentile(found, 90)) if found else None,
            "max_s": float(np.max(found)) if found else None}


def compare(engine, configs: dict[str, object], suites: dict[str, list], seeds: int,
            modes: Sequence[str] | None = None, progress: Callable[[int], None] | None = None) -> dict:
    """Run every (configuration, mode, suite, scenario, seed); ``modes`` None means none,
    alqt and every flqt-<regime> of each configuration."""
    jobs: list[Job] = []
    for label, settings in configs.items():
        engine.put_settings(label, settings)
        for mode in (modes or available_modes(settings)):
            if mode == NONE and label != next(iter(configs)):
                continue           # no control does not depend on the configuration: run it once
            for scenarios in suites.values():
                jobs += [Job(sc, label, mode, seed) for sc in scenarios for seed in noise_seeds(sc, seeds)]
    results, stats = engine.run(jobs, progress)
    by: dict[tuple, list] = {}
    suite_of = {sc.name: name for name, scenarios in suites.items() for sc in scenarios}
    for job, result in zip(jobs, results):
        by.setdefault((job.settings_key, job.controller, suite_of[job.scenario.name]), []).append(result)
    first = next(iter(configs))
    out: dict = {"seeds": seeds, "runs": len(jobs), "simulated_s": stats.simulated_s, "wall_s": stats.wall_s,
                 "sim_s_per_s": stats.sim_s_per_s, "workers": engine.worker_count(), "suites": {}}
    for suite in suites:
        baseline = by.get((first, NONE, suite))
        entry: dict = {"scenarios": len(suites[suite]), "configs": {}}
        for label, settings in configs.items():
            cfg: dict = {"modes": {}}
            figs_by_mode = {}
            for mode in (modes or available_modes(settings)):
                runs = by.get((label, mode, suite)) or (by.get((first, NONE, suite)) if mode == NONE else None)
                if not runs:
                    continue
                figs = scoring.figures(runs, baseline) if baseline else scoring.figures(runs, runs)
                figs_by_mode[mode] = figs
                cfg["modes"][mode] = {"figures": scoring.figures_json(figs),
                                      "compensation_rms_nm": scoring.compensation_rms_nm(runs),
                                      "commands_abs_nm": command_percentiles(sum(r.command_abs_counts for r in runs)),
                                      "commands_step_nm": command_percentiles(sum(r.command_step_counts for r in runs))}
            if ADAPTIVE in figs_by_mode and baseline:
                fixed = {m: f for m, f in figs_by_mode.items() if m.startswith("flqt-")}
                cfg["targets"] = scoring.target_rows(figs_by_mode[ADAPTIVE], fixed)
                runs = by[(label, ADAPTIVE, suite)]
                cfg["switch"] = {"delays": delay_summary(runs), "runs": switch_table(runs)}
            entry["configs"][label] = cfg
        out["suites"][suite] = entry
    for label in configs:
        engine.forget_settings(label)
    return out


def format_comparison(result: dict) -> str:
    """The comparison as text: per suite, configuration and road, the ALQT figures and ratios."""
    lines = [f"{result['runs']} runs on {result['workers']} workers: {result['simulated_s']:.0f} simulated s in "
             f"{result['wall_s']:.1f} s = {result['sim_s_per_s']:.0f} simulated s per wall s"]
    width = max([14] + [len(label) for entry in result["suites"].values() for label in entry["configs"]])
    head = (f"  {'config':{width}s} {'mode':12s} {'road':7s} {'shuffle_vs_rigid':>17s} {'residual_vs_rigid':>18s} "
            f"{'overshoot':>10s} {'speed_err':>9s} {'switch_ok':>9s}  ratios vs none (shuffle/residual/overshoot)")
    for suite, entry in result["suites"].items():
        lines.append(f"suite {suite} ({entry['scenarios']} scenarios x {result['seeds']} seeds)")
        lines.append(head)
        for label, cfg in entry["configs"].items():
            for mode, m in cfg["modes"].items():
                for road, f in m["figures"].items():
                    mm, rr = f["means"], f["ratios_vs_none"]
                    lines.append(f"  {label:{width}s} {mode:12s} {road:7s} "
                                 f"{_fixed(mm['shuffle_vs_rigid_rms'], '17.3f')} "
                                 f"{_fixed(mm['residual_vs_rigid_rms'], '18.4f')} {_fixed(mm['overshoot'], '10.3f')} "
                                 f"{_fixed(mm['speed_err_rms'], '9.4f')} {_fixed(mm['switch_ok'], '9.3f')}  "
                                 + "/".join(_fixed(rr[k], '.2f') for k in scoring.DAMPING))
            if "switch" in cfg:
                d = cfg["switch"]["delays"]
                lines.append(f"  {label}: switch delay after {d['changes']} road changes: mean "
                             f"{_s(d['mean_s'])}, p90 {_s(d['p90_s'])}, max {_s(d['max_s'])}, never {d['never']}")
            if "targets" in cfg:
                met = [r for r in cfg["targets"] if r["met"] is True]
                missed = [r for r in cfg["targets"] if r["met"] is False]
                lines.append(f"  {label}: targets met {len(met)}, not met {len(missed)}"
                             + "".join(f"\n      NOT met: {r['target']} on {r['road']}: {_v(r['measured'])} "
                                       f"(bound {_v(r['bound'])})" for r in missed))
    return "\n".join(lines)


def _fixed(v, spec: str) -> str:
    """``v`` formatted by ``spec`` ('17.3f'); None as '-' in the same width, so that the
    columns stay aligned."""
    return format("-", f">{spec.partition('.')[0]}") if v is None else format(v, spec)


def _s(v) -> str:
    return "-" if v is None else f"{v:.2f} s"


def _v(v) -> str:
    return "-" if v is None else f"{v:.3f}"


# -- the README's tables -----------------------------------------------------------------------
README_LABELS = {"config/ecu": "Table I", "tuned/ecu": "tuned"}


def readme_label(label: str) -> str:
    """config/ecu -> Table I, tuned/ecu@switch.tangent_model=all_roads -> tuned, switch.tangent_model = all_roads."""
    name, _, changes = label.partition("@")
    name = README_LABELS.get(name, name)
    return name if not changes else f"{name}, " + ", ".join(c.replace("=", " = ") for c in changes.split(","))


def _cell(value, spec: str) -> str:
    return "–" if value is None else format(value, spec)


def markdown_suite(result: dict, suite: str) -> str:
    """Per road: no control, then every configuration's ALQT, with the ratios against no
    control (the README's tuned-vs-Table-I tables)."""
    entry = result["suites"][suite]
    labels = list(entry["configs"])
    none = entry["configs"][labels[0]]["modes"][NONE]["figures"]
    lines = [f"| road | controller | shuffle_vs_rigid_rms | residual_vs_rigid_rms | overshoot | speed_err_rms | "
             f"switch_ok | combined score |",
             "|---|---|---|---|---|---|---|---|"]
    for road, base in none.items():
        rows = [("none", base)]
        for label in labels:
            f = entry["configs"][label]["modes"].get(ADAPTIVE, {}).get("figures", {}).get(road)
            if f is not None:
                rows.append((f"ALQT, {readme_label(label)}", f))
        for name, f in rows:
            m, r = f["means"], f["ratios_vs_none"]

            def with_ratio(key, spec):
                value = _cell(m[key], spec)
                return value if name == "none" or r.get(key) is None else f"{value} ({r[key]:.2f}×)"
            lines.append(f"| {road} | {name} | {with_ratio('shuffle_vs_rigid_rms', '.3f')} | "
                         f"{with_ratio('residual_vs_rigid_rms', '.4f')} | {with_ratio('overshoot', '.3f')} | "
                         f"{_cell(m['speed_err_rms'], '.4f')} | {_cell(m['switch_ok'], '.3f')} | "
                         f"{_cell(f.get('combined_score'), '.2f')} |")
    return "\n".join(lines)


def markdown_targets(result: dict, label: str) -> str:
    """The targets of one configuration on every suite: measured, bound, met."""
    lines = ["| suite | road | target | measured | bound | met |", "|---|---|---|---|---|---|"]
    for suite, entry in result["suites"].items():
        for row in entry["configs"][label].get("targets", []):
            met = {True: "yes", False: "**no**", None: "–"}[row["met"]]
            lines.append(f"| {suite} | {row['road']} | {row['target']} | {_cell(row['measured'], '.3f')} | "
                         f"{_cell(row['bound'], '.3f')} | {met} |")
    return "\n".join(lines)


def markdown_switch(result: dict) -> str:
    """The switch of every configuration (ALQT) on every suite: the delay after a road change
    and switch_ok per road."""
    lines = ["| suite | configuration | road changes | delay mean / p90 / max [s] | never | switch_ok per road |",
             "|---|---|---|---|---|---|"]
    for suite, entry in result["suites"].items():
        for label, cfg in entry["configs"].items():
            if "switch" not in cfg:
                continue
            d = cfg["switch"]["delays"]
            figs = cfg["modes"][ADAPTIVE]["figures"]
            per_road = ", ".join(f"{road} {_cell(f['means']['switch_ok'], '.3f')}" for road, f in figs.items()
                                 if road != scoring.CHANGE)
            lines.append(f"| {suite} | {readme_label(label)} | {d['changes']} | "
                         f"{_cell(d['mean_s'], '.2f')} / {_cell(d['p90_s'], '.2f')} / {_cell(d['max_s'], '.2f')} | "
                         f"{d['never']} | {per_road} |")
    return "\n".join(lines)
