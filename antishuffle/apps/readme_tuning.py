"""The README's tuning tables (generated blocks of ``readme_figures``): the suites, the
comparison tuned vs Table I vs none, the targets, the switch, the tune's Pareto front and
how long it took.

Sources: ``config`` (the suites' files), ``tuning`` (what ``antishuffle batch`` writes for
the comparison, docs/tuning/comparison.json, re-run by the tests) and ``tune`` (the full
tune's summary, docs/tuning/tune-summary.json: 200 trials, not re-run by CI).
"""

from __future__ import annotations

from antishuffle.apps.comparison import markdown_suite, markdown_switch, markdown_targets
from antishuffle.apps.suites import load_suite
from antishuffle.apps.suites import summary as suite_summary
from antishuffle.apps.tune_report import markdown_front

TUNED_LABEL = "tuned/ecu"


def suites_table(names: tuple[str, ...] = ("train", "test")) -> str:
    lines = ["| suite | scenarios | simulated s | windows per road | road changes (during a tip-in) | masses [kg] |",
             "|---|---|---|---|---|---|"]
    for name in names:
        s = suite_summary(load_suite(name))
        roads = ", ".join(f"{road} {n}" for road, n in s["segments_per_road"].items())
        lines.append(f"| {name} | {s['scenarios']} | {s['simulated_s']:.0f} | {roads} | {s['road_changes']} "
                     f"({s['changes_during_tip_in']}) | {s['mass_kg'][0]:.0f}-{s['mass_kg'][1]:.0f} |")
    return "\n".join(lines)


def tune_speed(tune: dict) -> str:
    study = tune["study"]
    load = tune.get("load_average")
    return (f"The full tune: {study['trials']['complete']} trials, {study['seeds']} noise seeds per scenario, on "
            f"the {study['suite']} suite in {study['wall_s_this_run'] / 60:.1f} min "
            f"({study['simulated_s_this_run']:.0f} simulated s, {study['sim_s_per_s_this_run']:.0f} per wall s"
            + (f"; 1-minute load average {load} on the 2 cores while it ran: other jobs shared them" if load else "")
            + ").")


def renderers() -> dict:
    """Block name -> function of the resolver (``readme_figures.block_renderers``)."""
    return {
        "tuning-suites": lambda r: suites_table(),
        "tuning-paper": lambda r: markdown_suite(r.document("tuning"), "paper"),
        "tuning-test": lambda r: markdown_suite(r.document("tuning"), "test"),
        "tuning-targets": lambda r: markdown_targets(r.document("tuning"), TUNED_LABEL),
        "tuning-switch": lambda r: markdown_switch(r.document("tuning")),
        "tuning-front": lambda r: markdown_front(r.document("tune")["study"]),
        "tuning-speed": lambda r: tune_speed(r.document("tune")),
    }
