"""``antishuffle simulate``: the paper's experiment offline (plant + ECU core, no bus)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tqdm import tqdm

from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import compute_metrics, run_notes
from antishuffle.apps.report import coverage_lines, format_table, run_result, write_json
from antishuffle.resources import config_file
from ecu.config import EcuSettings, load_ecu_settings
from ecu.controller import MODE_ADAPTIVE, available_modes
from plant_sim.scenario import Scenario, load_scenario
from plant_sim.sensors import seed_argument
from plant_sim.trace import Trace


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper", help="scenario name in config/scenarios or a path (default: paper)")
    parser.add_argument("--controller", default=MODE_ADAPTIVE,
                        help="none, flqt-<regime> (e.g. flqt-dry), alqt, or all (default: alqt)")
    parser.add_argument("--ecu-config", type=Path, default=None, help="ECU config file (default: config/ecu.toml)")
    parser.add_argument("--seed", type=seed_argument, default=None, help="sensor-noise seed (default: the scenario's)")
    parser.add_argument("--no-noise", action="store_true", help="noise-free sensors")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="write the metrics as JSON (one object; a list of them with --controller all)")
    parser.add_argument("--plot", type=Path, default=None, metavar="DIR", help="write the figures (Figs. 3, 6-8) to DIR")


def simulate_runs(scenario: Scenario, settings: EcuSettings, controllers: list[str], *,
                  seed: int | None, noise: bool | None, show_progress: bool = True) -> list[tuple[Trace, dict]]:
    """Run every controller on the scenario; returns (trace, result JSON) pairs."""
    runs = []
    for controller in controllers:
        with tqdm(total=round(scenario.duration_s, 6), desc=f"{scenario.name}/{controller}", unit="sim-s",
                  file=sys.stderr, disable=not show_progress or None, leave=False,
                  bar_format="{desc}: {percentage:3.0f}% |{bar}| {n:.1f}/{total:.1f} sim-s") as bar:
            def progress(t_s: float) -> None:
                bar.update(t_s - bar.n)
            trace = run_closed_loop(scenario, settings, controller, seed=seed, noise=noise, progress=progress)
        runs.append((trace, run_result(controller, scenario.name, compute_metrics(trace, settings.regimes))))
    return runs


def write_figures(runs: list[tuple[Trace, dict]], scenario: Scenario, settings: EcuSettings, out_dir: Path) -> list[Path]:
    # matplotlib (0.3-0.6 s of imports) only when figures are asked for
    from antishuffle.apps.plots import plot_comparison, plot_friction_curves, plot_slope_estimate

    traces = [trace for trace, _ in runs]
    written = plot_comparison(traces, scenario.roads, out_dir)
    adaptive = next((t for t in traces if t.controller == MODE_ADAPTIVE), traces[-1])
    written.append(plot_slope_estimate(adaptive, settings.regimes, scenario.roads, out_dir))
    written.append(plot_friction_curves(scenario.roads, out_dir))
    return written


def run(args: argparse.Namespace) -> int:
    settings = load_ecu_settings(args.ecu_config or config_file("ecu.toml"))
    scenario = load_scenario(args.scenario)
    modes = available_modes(settings)
    if args.controller == "all":
        controllers = modes
    elif args.controller in modes:
        controllers = [args.controller]
    else:
        print(f"error: unknown controller '{args.controller}' (known: {', '.join(modes)}, all)", file=sys.stderr)
        return 2
    runs = simulate_runs(scenario, settings, controllers, seed=args.seed,
                         noise=False if args.no_noise else None)
    results = [result for _, result in runs]
    print(f"scenario {scenario.name}: {scenario.description}")
    print(format_table(results))
    notes = {trace.controller: run_notes(trace, scenario.params, scenario.plant_step_s) for trace, _ in runs}
    for line in coverage_lines({controller: lines for controller, (lines, _) in notes.items()}):
        print(line)
    if args.json:
        write_json(args.json, results if args.controller == "all" else results[0])
        print(f"metrics written to {args.json}")
    if args.plot:
        for path in write_figures(runs, scenario, settings, args.plot):
            print(f"figure {path}")
    # results of an integration that left its stability region are printed, not passed as good
    return 0 if all(trusted for _, trusted in notes.values()) else 1
