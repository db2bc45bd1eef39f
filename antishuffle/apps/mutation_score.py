"""Mutation score of the safety modules: mutmut over them, the share of mutants killed per module.

The modules and the fast unit tests that guard them are ``[tool.mutmut]`` of pyproject.toml
(``only_mutate``, ``pytest_add_cli_args_test_selection``).  ``run_mutmut`` starts ``mutmut run``
in the repository, from an empty ``mutants/`` directory unless ``--incremental`` (mutmut's cache:
it keeps verdicts of unchanged functions, also after a test changed), and reads the verdicts
from ``mutmut results --all``; each mutant counts for the module whose dotted name starts its key.

A mutant is *killed* when a test failed or timed out with it (an endless loop is caught too);
every other verdict (survived, no tests, suspicious, not checked) counts against the score.
Mutants that cannot change behaviour are not generated: their line carries ``# pragma: no
mutate`` with the reason next to it.  ``MIN_SCORE_PCT`` is the bar of issue 11.

    scripts/mutation-score --json ci-artifacts/mutation/mutation.json   # what CI runs
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

from antishuffle.apps.bench.common import children_cpu_s, machine
from antishuffle.command import run_cli

REPO = Path(__file__).resolve().parents[2]
MIN_SCORE_PCT = 95.0
KILLED = frozenset({"killed", "timeout"})

_RESULT_LINE = re.compile(r"^\s*(\S+__mutmut_\d+):\s*(.+?)\s*$")


def mutmut_config(repo: Path = REPO) -> dict:
    return tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["mutmut"]


def module_of(mutant: str, modules: list[str]) -> str | None:
    """The module (a path of ``only_mutate``) a mutant key belongs to: the longest dotted
    module name that starts the key (``ecu.envelope.xǁOutputEnvelopeǁapply__mutmut_3``)."""
    best = None
    for path in modules:
        dotted = path.removesuffix(".py").replace("/", ".")
        if mutant.startswith(dotted + ".") and (best is None or len(dotted) > len(best[1])):
            best = (path, dotted)
    return best[0] if best else None


def parse_results(text: str, modules: list[str]) -> dict[str, dict[str, str]]:
    """``mutmut results --all`` output -> {module: {mutant: verdict}}."""
    by_module: dict[str, dict[str, str]] = {m: {} for m in modules}
    for line in text.splitlines():
        match = _RESULT_LINE.match(line)
        if not match:
            continue
        module = module_of(match[1], modules)
        if module is not None:
            by_module[module][match[1]] = match[2]
    return by_module


def scores(by_module: dict[str, dict[str, str]]) -> list[dict]:
    rows = []
    for module, verdicts in by_module.items():
        killed = sum(v in KILLED for v in verdicts.values())
        survivors = sorted(k for k, v in verdicts.items() if v not in KILLED)
        rows.append({
            "module": module, "mutants": len(verdicts), "killed": killed,
            "timeouts": sum(v == "timeout" for v in verdicts.values()),
            "score_pct": 100.0 * killed / len(verdicts) if verdicts else None,
            "not_killed": {k: verdicts[k] for k in survivors},
        })
    return rows


def run_mutmut(max_children: int, *, incremental: bool = False, repo: Path = REPO) -> tuple[str, float, float]:
    """``mutmut run`` then ``mutmut results --all``; (results text, wall s, CPU s of the run)."""
    mutmut = shutil.which("mutmut", path=str(Path(sys.executable).parent)) or shutil.which("mutmut")
    if mutmut is None:
        raise SystemExit("error: mutmut is not installed; `pip install -e '.[test]'` installs it")
    if not incremental:
        shutil.rmtree(repo / "mutants", ignore_errors=True)
    start, cpu_before_s = time.perf_counter(), children_cpu_s()
    proc = subprocess.run([mutmut, "run", "--max-children", str(max_children)], cwd=repo,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall_s = time.perf_counter() - start
    cpu_s = children_cpu_s() - cpu_before_s
    if proc.returncode != 0:
        raise SystemExit(f"error: mutmut run exited {proc.returncode}:\n{proc.stdout[-3000:]}")
    results = subprocess.run([mutmut, "results", "--all", "true"], cwd=repo, capture_output=True, text=True,
                             check=True)
    return results.stdout, wall_s, cpu_s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mutation-score", description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, help="write the scores here")
    parser.add_argument("--max-children", type=int, default=os.cpu_count() or 1,
                        help="mutants tested in parallel (default: one per core)")
    parser.add_argument("--incremental", action="store_true",
                        help="keep mutmut's cache (mutants/): only changed functions are tested again")
    parser.add_argument("--min-score", type=float, default=MIN_SCORE_PCT,
                        help="exit 1 when a module scores below this (percent; default %(default)s)")
    args = parser.parse_args(argv)
    modules = list(mutmut_config()["only_mutate"])
    text, wall_s, cpu_s = run_mutmut(args.max_children, incremental=args.incremental)
    rows = scores(parse_results(text, modules))
    below = []
    for row in rows:
        score = row["score_pct"]
        print(f"{row['module']:<28} {row['killed']:>4}/{row['mutants']:<4} killed  "
              + (f"{score:6.2f} %" if score is not None else "   no mutants"))
        for key, verdict in row["not_killed"].items():
            print(f"    {verdict}: {key}  (mutmut show {key})")
        if score is None or score < args.min_score:
            below.append(row["module"])
    total = sum(r["mutants"] for r in rows)
    killed = sum(r["killed"] for r in rows)
    print(f"all: {killed}/{total} killed, {wall_s:.0f} s wall, {cpu_s:.0f} s CPU on {os.cpu_count()} cores "
          f"({args.max_children} in parallel)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "tool": f"mutmut {importlib.metadata.version('mutmut')}", "min_score_pct": args.min_score, "modules": rows,
            "total": {"mutants": total, "killed": killed, "score_pct": 100.0 * killed / total if total else None},
            "run": {"wall_s": wall_s, "cpu_s": cpu_s, "max_children": args.max_children},
            "machine": machine(),
        }, indent=2) + "\n")
    if below:
        print(f"below {args.min_score:g} % killed: {', '.join(below)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
