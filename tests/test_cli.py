"""The command line: ``antishuffle --help`` loads no subcommand; each subcommand loads and
describes itself; the services' ``python -m`` entry points answer like ``antishuffle``; every
entry point ends quietly when the reader of its output has gone (``| head``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from antishuffle.apps import cli
from antishuffle.command import CLOSED_PIPE_EXIT, run_cli
from antishuffle.resources import config_file

REPO = Path(__file__).resolve().parents[1]
GOLDEN_LOG = REPO / "tests/data/golden-alqt.blf"

_MODULES_AFTER_HELP = """
import json, sys
from antishuffle.apps import cli
try:
    cli.main(["--help"])
except SystemExit as exc:
    code = exc.code
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""


def test_top_level_help_loads_no_subcommand_and_nothing_heavy():
    proc = subprocess.run([sys.executable, "-c", _MODULES_AFTER_HELP], capture_output=True, text=True, check=True)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    loaded = set(result["modules"])
    assert result["code"] == 0
    assert not {c.module for c in cli.SUBCOMMANDS} & loaded
    heavy = {"numpy", "scipy", "can", "cantools", "zenoh", "pydantic", "numba", "matplotlib", "threadpoolctl"}
    assert not heavy & {name.split(".")[0] for name in loaded}
    ours = sorted(name for name in loaded if name.split(".")[0] in ("antishuffle", "ecu", "plant_sim"))
    assert ours == ["antishuffle", "antishuffle.apps", "antishuffle.apps.cli", "antishuffle.command",
                    "antishuffle.errors"]


def test_top_level_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = " ".join(capsys.readouterr().out.split())   # argparse wraps the help lines
    for command in cli.SUBCOMMANDS:
        assert f"{command.name} {command.help}" in out


@pytest.mark.parametrize("command", cli.SUBCOMMANDS, ids=lambda c: c.name)
def test_each_subcommand_describes_itself(command, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([command.name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: antishuffle {command.name}")
    module_doc = sys.modules[command.module].__doc__
    assert module_doc.strip().splitlines()[0] in out


@pytest.mark.parametrize("argv, message", [([], "required: COMMAND"), (["simulat"], "invalid choice: 'simulat'")])
def test_a_missing_or_unknown_command_is_a_usage_error(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("command", ["simulate", "demo"])
@pytest.mark.parametrize("seed, message", [("-3", "-3: a noise seed is a whole number >= 0"),
                                           ("1.5", "'1.5' is not a whole number")])
def test_a_seed_numpy_cannot_take_is_a_usage_error(command, seed, message, capsys):
    """Refused while parsing (it was numpy's ValueError, a traceback, once the run started)."""
    with pytest.raises(SystemExit) as exc:
        cli.main([command, "--seed", seed])
    assert exc.value.code == 2
    assert f"argument --seed: {message}" in capsys.readouterr().err


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("antishuffle ")


@pytest.mark.parametrize("package, prog", [("ecu", "python -m ecu"), ("plant_sim", "python -m plant_sim")])
def test_the_services_run_alone(package, prog):
    proc = subprocess.run([sys.executable, "-m", package, "--help"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"usage: {prog}")


def test_a_bad_config_is_one_line_per_problem_and_exit_2(tmp_path):
    bad = tmp_path / "plant.toml"
    bad.write_text("scenario = 3\n")
    proc = subprocess.run([sys.executable, "-m", "plant_sim", "--config", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"configuration error: {bad}: key 'scenario': Input should be a valid string, got 3",
        f"configuration error: {bad}: key 'bus': missing required key",
        f"configuration error: {bad}: key 'pacing': missing required key"], proc.stderr


def test_a_scenario_with_three_errors_prints_three_lines(tmp_path):
    """The newcomer's copy of paper.toml with three mistakes: three lines, each with file and key."""
    scenario = tmp_path / "my.toml"
    scenario.write_text(config_file("scenarios", "paper.toml").read_text()
                        .replace("duration_s = 10.0", 'duration_s = "ten"')
                        .replace("initial_speed_m_s = 5.0", "initial_speed_m_s = -5.0")
                        .replace("seed = 1", "seed = 1.5"))
    proc = subprocess.run([sys.executable, "-m", "antishuffle.apps.cli", "simulate", "--scenario", str(scenario),
                           "--controller", "alqt"], capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert [line.split(": ")[2] for line in lines] == [
        "key 'duration_s'", "key 'initial_speed_m_s'", "key 'noise.seed'"], proc.stderr
    assert all(line.startswith(f"configuration error: {scenario}: key '") for line in lines), proc.stderr
    assert "got \"ten\"" in lines[0] and "greater than 0" in lines[1] and "got 1.5" in lines[2], proc.stderr


def _into_closed_pipe(argv: list[str]) -> subprocess.CompletedProcess:
    """``argv`` with stdout a pipe whose reader has already gone, like ``| head`` after its lines."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        return subprocess.run(argv, stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=300, cwd=REPO)
    finally:
        os.close(write_end)


def test_a_closed_pipe_ends_a_command_quietly():
    proc = _into_closed_pipe([sys.executable, "-m", "antishuffle.apps.cli", "timing", str(GOLDEN_LOG)])
    assert (proc.returncode, proc.stderr) == (CLOSED_PIPE_EXIT, "")


@pytest.mark.parametrize("argv", [
    ["-m", "antishuffle.apps.cli", "--help"],
    ["-m", "antishuffle.apps.cli", "timing", "--help"],
    ["-m", "ecu", "--help"],
    ["-m", "plant_sim", "--help"],
    ["-m", "antishuffle.apps.batch", "--help"],
    ["-m", "antishuffle.apps.bench.soak", "--help"],
    ["scripts/readme-figures", "--list"],
    ["scripts/fuzz-receive", "--frames", "10"],
], ids=" ".join)
def test_every_entry_point_ends_quietly_on_a_closed_pipe(argv):
    """Help text is flushed at exit (exit code 0 if it fitted the buffer), longer output breaks
    the pipe while it is written (141): either way no traceback, no "Exception ignored"."""
    proc = _into_closed_pipe([sys.executable, *argv])
    assert proc.returncode in (0, CLOSED_PIPE_EXIT) and proc.stderr == "", (proc.returncode, proc.stderr)


def test_a_broken_pipe_that_is_not_stdout_is_an_error(capsys):
    """A socket's broken pipe must not pass for a closed ``| head``: stdout here is healthy."""
    def send_on_a_dead_socket() -> int:
        raise BrokenPipeError(32, "Broken pipe")

    with pytest.raises(BrokenPipeError):
        run_cli(send_on_a_dead_socket)
