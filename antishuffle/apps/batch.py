"""``antishuffle batch``: many closed-loop runs -- ECU configurations x controllers x scenarios
and suites x noise seeds -- on the Dask engine (engine.py), compared per road.

    antishuffle batch [--scenario paper] [--suite test] [--ecu-config FILE ...] [--controllers all]
                      [--seeds 5] [--scheduler tcp://HOST:8786] [--workers N] [--json FILE]

Each ``--ecu-config`` is one configuration (labelled by its file name; default config/ecu.toml,
Table I), optionally with values changed after an ``@``: ``FILE@section.key=value,...`` (e.g.
``config/ecu.toml@envelope.max_abs_nm=1000,envelope.max_rate_nm_s=1e6`` lifts the envelope,
``config/tuned/ecu.toml@switch.tangent_model=all_roads``), validated like the file itself; ``--scenario`` and ``--suite`` may be repeated and mixed.  Prints, per suite and
configuration, the metrics per road class with their ratios against no control, the issue's
targets, the switch's delay after road changes and how fast the batch ran; ``--json`` writes
all of it, including every run's switch figures and the distribution of the commands
(|compensation| and its change per cycle), e.g. for choosing the output envelope::

    antishuffle batch --scenario paper --suite train --suite test --controllers alqt \\
        --ecu-config config/ecu.toml --json commands.json     # -> suites.*.configs.*.modes.alqt.commands_*

``run_batch`` is the programmatic form the benchmarks use (seeds x controllers on one
scenario): the rate is measured from the first submit, the cluster's start-up apart.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from antishuffle.apps.comparison import compare, format_comparison
from antishuffle.apps.engine import Engine, EngineError, Job
from antishuffle.apps.suites import load_suite
from antishuffle.command import run_cli
from antishuffle.config.loader import ConfigError, read_toml
from antishuffle.resources import config_file
from ecu.config import ecu_settings_from_data, load_ecu_settings
from ecu.controller import available_modes
from plant_sim.scenario import load_scenario


@dataclass(frozen=True)
class BatchJob:
    scenario: str          # name in config/scenarios or a path
    controller: str
    seed: int | None = None      # sensor-noise seed (None: the scenario's)


@dataclass
class BatchResult:
    jobs: list[BatchJob]
    metrics: list[dict]                  # per job: road -> metric name -> value (compute_metrics)
    simulated_s: float                   # sum of the jobs' scenario durations
    wall_s: float                        # from the first submit to the last result
    start_up_s: float                    # starting the cluster (workers spawned, kernels loaded)
    workers: int
    job_compute_s: list[float] = field(default_factory=list)   # per job, inside its worker
    parent_peak_rss_kb: int = 0          # the calling process, over its whole life so far
    worker_peak_rss_kb: int = 0          # the largest worker's peak (each reports its own)

    @property
    def sim_s_per_s(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def sim_s_per_s_with_start_up(self) -> float:
        total = self.wall_s + self.start_up_s
        return self.simulated_s / total if total > 0 else float("nan")


def make_jobs(scenario: str, controllers: list[str], seeds: list[int]) -> list[BatchJob]:
    return [BatchJob(scenario, controller, seed) for seed in seeds for controller in controllers]


def _peak_rss_kb() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def run_batch(jobs: list[BatchJob], *, workers: int | None = None, ecu_config: Path | None = None,
              scheduler: str | None = None, chunk: int = 4) -> BatchResult:
    """Run ``jobs`` on the engine (a local cluster of ``workers`` processes by default)."""
    settings = load_ecu_settings(ecu_config or config_file("ecu.toml"))
    scenarios = {name: load_scenario(name) for name in {j.scenario for j in jobs}}
    if workers is None and scheduler is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        workers = max(1, min(workers, len(jobs))) if jobs else 1
    with Engine(scheduler, workers, chunk=chunk) as engine:
        engine.put_settings("batch", settings)
        results, stats = engine.run([Job(scenarios[j.scenario], "batch", j.controller, j.seed) for j in jobs])
        worker_rss = engine.client.run(_peak_rss_kb)
        return BatchResult(
            jobs=list(jobs), metrics=[r.segments for r in results], simulated_s=stats.simulated_s,
            wall_s=stats.wall_s, start_up_s=engine.start_up_s, workers=engine.worker_count(),
            job_compute_s=stats.compute_s, parent_peak_rss_kb=_peak_rss_kb(),
            worker_peak_rss_kb=max(worker_rss.values(), default=0))


def summarize(result: BatchResult, metric: str = "residual_rms") -> dict[str, dict[str, tuple[float, float]]]:
    """controller -> road -> (mean, std) of ``metric`` over the seeds."""
    values: dict[str, dict[str, list[float]]] = {}
    for job, metrics in zip(result.jobs, result.metrics):
        for road, m in metrics.items():
            if m.get(metric) is not None:
                values.setdefault(job.controller, {}).setdefault(road, []).append(m[metric])
    return {c: {road: (float(np.mean(v)), float(np.std(v))) for road, v in roads.items()}
            for c, roads in values.items()}


# -- the subcommand ---------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", action="append", default=[], metavar="NAME",
                        help="scenario name in config/scenarios or a path (repeatable)")
    parser.add_argument("--suite", action="append", default=[], metavar="NAME",
                        help="scenario suite in config/suites or a path (repeatable)")
    parser.add_argument("--ecu-config", action="append", default=[], metavar="FILE[@KEY=VALUE,...]",
                        help="ECU configuration to compare (repeatable; default config/ecu.toml); after @ "
                             "dotted keys to change, e.g. config/ecu.toml@switch.dwell_s=0.02")
    parser.add_argument("--controllers", default="all",
                        help="comma-separated modes, or all: none, alqt and every flqt-<regime> (default)")
    parser.add_argument("--seeds", type=int, default=5, help="noise seeds per scenario (default 5)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="an existing Dask scheduler, e.g. tcp://127.0.0.1:8786 (default: a local cluster)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes of the local cluster (default: CPUs)")
    parser.add_argument("--chunk", type=int, default=4, help="runs per Dask task (default 4)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the whole comparison as JSON")
    parser.add_argument("--no-progress", action="store_true")


def load_config_variant(text: str):
    """``FILE[@section.key=value,...]`` -> (path, changes, settings); a value is read as TOML
    (a number, true/false, a quoted or a bare string)."""
    path_text, _, changes_text = text.partition("@")
    path = Path(path_text)
    data = read_toml(path)
    changes = {}
    for item in filter(None, (part.strip() for part in changes_text.split(","))):
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(path, item, "expected section.key=value after @")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        *sections, last = key.strip().split(".")
        node = data
        for name in sections:      # a missing section is made (the schema then judges it)
            node = node.setdefault(name, {})
            if not isinstance(node, dict):
                raise ConfigError(path, key.strip(), f"'{name}' is a value, not a section")
        node[last] = value
        changes[key.strip()] = value
    return path, changes, ecu_settings_from_data(data, path)


def config_label(path: Path, taken: set[str], changes: dict | None = None) -> str:
    """A short unique label for a configuration file: config/tuned/ecu.toml -> tuned/ecu."""
    parts = path.with_suffix("").parts
    label = "/".join(parts[-2:]) if len(parts) > 1 and parts[-1] == "ecu" else parts[-1]
    if changes:
        label += "@" + ",".join(f"{k}={v}" for k, v in changes.items())
    base, n = label, 2
    while label in taken:
        label, n = f"{base}-{n}", n + 1
    taken.add(label)
    return label


def run(args: argparse.Namespace) -> int:
    if args.seeds < 1:
        print("error: --seeds must be at least 1", file=sys.stderr)
        return 2
    texts = args.ecu_config or [str(config_file("ecu.toml"))]
    taken: set[str] = set()
    configs, paths = {}, []
    for text in texts:
        path, changes, settings = load_config_variant(text)
        configs[config_label(path, taken, changes)] = settings
        paths.append(text)
    suites: dict[str, list] = {}
    for name in args.scenario or ([] if args.suite else ["paper"]):
        sc = load_scenario(name)
        suites[sc.name] = [sc]
    for name in args.suite:
        suite = load_suite(name)
        suites[suite.config.name] = [load_scenario(p) for p in suite.scenario_paths()]
    modes = None
    if args.controllers != "all":
        modes = args.controllers.split(",")
        for label, settings in configs.items():
            unknown = [m for m in modes if m not in available_modes(settings)]
            if unknown:
                print(f"error: unknown controller(s) {', '.join(unknown)} for {label} "
                      f"(known: {', '.join(available_modes(settings))})", file=sys.stderr)
                return 2
        if "none" not in modes:
            modes = ["none", *modes]   # the ratios need the runs without control
    try:
        with Engine(args.scheduler, args.workers, chunk=args.chunk) as engine:
            total = sum(len(s) for s in suites.values()) * args.seeds * sum(
                len(modes or available_modes(st)) for st in configs.values())
            with tqdm(total=total, unit="run", desc="batch", file=sys.stderr,
                      disable=args.no_progress or None) as bar:
                result = compare(engine, configs, suites, args.seeds, modes, progress=bar.update)
            result["start_up_s"] = engine.start_up_s
    except EngineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    result["configs"] = {label: str(path) for label, path in zip(configs, paths)}
    # what to pass to `antishuffle batch` to run the same again (tests/tuning/test_readme_figures.py does)
    result["reproduce"] = {"scenario": list(args.scenario), "suite": list(args.suite),
                           "ecu_config": list(args.ecu_config), "controllers": args.controllers,
                           "seeds": args.seeds}
    print(format_comparison(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, allow_nan=False, default=_jsonable) + "\n")
        print(f"comparison written to {args.json}")
    return 0


def _jsonable(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="antishuffle batch", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(run_cli(main))
