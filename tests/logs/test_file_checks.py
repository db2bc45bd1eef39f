"""The log commands refuse a file they must not or cannot use, before any work, with one
line naming the file and the fix: an output that is an input (it would be overwritten) or
another output."""

from __future__ import annotations

import os
import shutil

import pytest
from logs_helpers import GOLDEN_LOG

from antishuffle.apps.cli import main as cli_main

# each command with every output option; {log} is the input, {out} the clashing path
OVERWRITING_RUNS = {
    "convert": ["convert", "{log}", "{out}", "--force"],
    "replay --out": ["replay", "{log}", "--out", "{out}"],
    "replay --csv": ["replay", "{log}", "--csv", "{out}"],
    "replay --json": ["replay", "{log}", "--json", "{out}"],
    "timing --json": ["timing", "{log}", "--json", "{out}"],
    "timing --histogram": ["timing", "{log}", "--histogram", "{out}"],
}


def _aliases(log):
    """The input under other names: itself, through ./, a symlink, a hard link."""
    os.symlink(log, log.parent / "sym.blf")
    os.link(log, log.parent / "hard.blf")
    return [log, log.parent / "." / log.name, log.parent / "sym.blf", log.parent / "hard.blf"]


@pytest.mark.parametrize("run", sorted(OVERWRITING_RUNS))
def test_no_command_overwrites_its_input(tmp_path, capsys, run):
    log = tmp_path / "in.blf"
    shutil.copy(GOLDEN_LOG, log)
    original = log.read_bytes()
    for alias in _aliases(log):
        argv = [a.format(log=log, out=alias) for a in OVERWRITING_RUNS[run]]
        assert cli_main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "it would be overwritten; give" in err, err
        assert log.read_bytes() == original


def test_two_outputs_on_one_file_are_refused(tmp_path, capsys):
    both = tmp_path / "out.json"
    assert cli_main(["replay", str(GOLDEN_LOG), "--csv", str(both), "--json", str(both)]) == 2
    assert capsys.readouterr().err.strip() == (f"error: --json {both} is also --csv: one would overwrite "
                                               "the other; give --json another file")
    assert not both.exists()
