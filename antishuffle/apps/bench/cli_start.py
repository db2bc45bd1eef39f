"""Start-up of the command line: ``antishuffle --help`` and ``antishuffle simulate --help``
against ``python -c pass``, each a fresh process, measured in the same run.

    python -m antishuffle.apps.bench.cli_start [--quick] [--json FILE]

The three commands run round-robin (one of each per round, after one untimed round), so
that whatever else the machine does meanwhile weighs on all three alike; the figures are
the medians of the wall times and their ratios to ``python -c pass``:

    help_ratio           antishuffle --help: the parser and the list of subcommands, none loaded
    simulate_help_ratio  antishuffle simulate --help: loads the simulate module (numerics, scipy)
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

from antishuffle.apps.bench.common import percentiles, ratio, standalone_main
from antishuffle.command import run_cli


def commands() -> dict[str, list[str]]:
    """The console script next to this interpreter (what a user runs), else ``-m``."""
    script = shutil.which("antishuffle", path=str(Path(sys.executable).parent))
    cli = [script] if script else [sys.executable, "-m", "antishuffle.apps.cli"]
    return {"python_pass": [sys.executable, "-c", "pass"], "help": [*cli, "--help"],
            "simulate_help": [*cli, "simulate", "--help"]}


def _wall_s(command: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=300)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited {proc.returncode}: {proc.stderr.decode()[-300:]}")
    return elapsed


def run(quick: bool = False) -> dict:
    rounds = 5 if quick else 15
    cmds = commands()
    for command in cmds.values():  # untimed: the page cache, the bytecode cache
        _wall_s(command)
    times: dict[str, list[float]] = {name: [] for name in cmds}
    for _ in range(rounds):
        for name, command in cmds.items():
            times[name].append(_wall_s(command) * 1e3)
    medians = {name: statistics.median(samples) for name, samples in times.items()}
    return {
        "rounds": rounds, "commands": {name: " ".join(c) for name, c in cmds.items()},
        "ms": {name: percentiles(samples) for name, samples in times.items()},
        "python_pass_ms": medians["python_pass"], "help_ms": medians["help"],
        "simulate_help_ms": medians["simulate_help"],
        "help_ratio": ratio(medians["help"], medians["python_pass"]),
        "simulate_help_ratio": ratio(medians["simulate_help"], medians["python_pass"]),
    }


def report(r: dict) -> list[str]:
    return [
        f"Command-line start-up (median of {r['rounds']} fresh processes each, round-robin)",
        f"  python -c pass {r['python_pass_ms']:.0f} ms; antishuffle --help {r['help_ms']:.0f} ms "
        f"(x{r['help_ratio']:.1f}); antishuffle simulate --help {r['simulate_help_ms']:.0f} ms "
        f"(x{r['simulate_help_ratio']:.1f})",
    ]


def main(argv: list[str] | None = None) -> int:
    return standalone_main(__doc__, run, report, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main))
