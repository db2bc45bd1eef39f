"""The command line: ``antishuffle --help`` loads no subcommand; each subcommand loads and
describes itself; the services' ``python -m`` entry points answer like ``antishuffle``."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from antishuffle.apps import cli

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


def test_a_bad_config_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "plant.toml"
    bad.write_text("scenario = 3\n")
    proc = subprocess.run([sys.executable, "-m", "plant_sim", "--config", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"configuration error: {bad}: key 'scenario'"), proc.stderr
    assert "Traceback" not in proc.stderr
