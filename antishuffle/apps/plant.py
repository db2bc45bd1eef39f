"""``antishuffle plant``: run the plant simulator process on a bus, then print its metrics.

The plant itself (``python -m plant_sim``) knows only the bus contract.  The metrics of its
run need the ECU's Table I as well (``switch_ok`` compares the weight set the ECU reported
with the one designed for the true road), so this command reads the ECU's configuration
(``--ecu-config``) next to the plant's options.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from antishuffle.apps.metrics import compute_metrics, run_notes
from antishuffle.apps.report import bus_run_note, coverage_lines, format_table, run_result, write_json
from antishuffle.resources import config_file
from ecu.config import load_ecu_settings
from plant_sim import main as plant_main


def add_arguments(parser: argparse.ArgumentParser) -> None:
    plant_main.add_arguments(parser)
    parser.add_argument("--label", default="bus", help="controller name written into the metrics JSON")
    parser.add_argument("--ecu-config", type=Path, default=None,
                        help="the ECU's Table I rows, for switch_ok (default: config/ecu.toml)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the metrics JSON (schema of simulate --json)")


def run(args: argparse.Namespace) -> int:
    settings = load_ecu_settings(args.ecu_config or config_file("ecu.toml"))  # a bad file stops us before the run
    plant = plant_main.run_plant(args)
    trusted = True
    if plant.trace is not None:
        result = run_result(args.label, plant.scenario.name, compute_metrics(plant.trace, settings.regimes))
        print(format_table([result], note=bus_run_note(settings.period_s)))
        sc = plant.scenario
        lines, trusted = run_notes(plant.trace, sc.params, sc.plant_step_s)
        for line in coverage_lines({args.label: lines}):
            print(line)
        if args.json:
            write_json(args.json, result)
    plant_main.print_summary(plant)
    return 0 if plant.complete and trusted else 1
