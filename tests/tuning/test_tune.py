"""`antishuffle tune`: the same small study on a real Dask cluster and locally, a tune killed
mid-run and resumed (no finished trial lost, the interrupted ones run again), the outputs
(a complete ECU configuration the simulator loads, the report and its figures), and the
one-line errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from antishuffle.apps.cli import main as cli_main
from antishuffle.apps.tune import open_storage
from ecu.config import load_ecu_settings

BIN = Path(sys.executable).parent


def _study(out: Path):
    storage, _ = open_storage(None, out)
    return optuna.load_study(study_name="antishuffle", storage=storage)


def _complete(out: Path):
    """The trials that ran (a point that is no valid configuration is told, not run)."""
    return {t.number: t for t in _study(out).get_trials(states=(TrialState.COMPLETE,)) if "invalid" not in t.user_attrs}


def _args(tiny_suite, out: Path, trials: int, *extra: str) -> list[str]:
    return ["tune", "--suite", str(tiny_suite), "--trials", str(trials), "--seeds", "1", "--out", str(out),
            "--no-progress", "--parallel", "2", *extra]


def test_a_small_tune_on_the_cluster_equals_a_local_tune(dask_cluster, tiny_suite, tmp_path):
    no_report = ("--no-report",)
    assert cli_main(_args(tiny_suite, tmp_path / "remote", 4, "--scheduler", dask_cluster.address, *no_report)) == 0
    assert cli_main(_args(tiny_suite, tmp_path / "local", 4, "--workers", "1", *no_report)) == 0
    remote, local = _complete(tmp_path / "remote"), _complete(tmp_path / "local")
    assert len(remote) == len(local) == 4
    for number, trial in remote.items():
        assert trial.params == local[number].params
        assert trial.values == local[number].values
        assert trial.user_attrs["figures"] == local[number].user_attrs["figures"]
    assert (tmp_path / "remote" / "ecu-tuned.toml").read_text() == (tmp_path / "local" / "ecu-tuned.toml").read_text()


def test_killed_and_resumed_without_losing_a_trial(tiny_suite, tmp_path):
    out = tmp_path / "t"
    argv = [str(BIN / "antishuffle"), *_args(tiny_suite, out, 8, "--workers", "1", "--no-report")]
    proc = subprocess.Popen(argv, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not (out / "study.journal").exists() or len(_complete(out)) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the tune did not finish two trials"
            time.sleep(0.3)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)     # the tune and its local cluster: the group it leads
        proc.wait(timeout=30)
    study = _study(out)
    before = _complete(out)
    interrupted = [t for t in study.get_trials(states=(TrialState.RUNNING,))]
    assert 2 <= len(before) < 8
    assert cli_main(_args(tiny_suite, out, 8, "--workers", "1", "--no-report", "--resume")) == 0
    study = _study(out)
    after = _complete(out)
    assert len(after) == 8
    for number, trial in before.items():            # nothing finished is lost or changed
        assert after[number].params == trial.params and after[number].values == trial.values
    retried = {t.user_attrs.get("retry_of") for t in after.values()}
    for trial in interrupted:                        # what was running runs again, same parameters
        assert study.trials[trial.number].state == TrialState.FAIL
        assert trial.number in retried
        again = next(t for t in after.values() if t.user_attrs.get("retry_of") == trial.number)
        # (a trial killed while its parameters were being drawn gets the rest drawn anew)
        assert {k: again.params[k] for k in trial.params} == trial.params


def test_outputs_and_report(tiny_suite, tmp_path):
    out = tmp_path / "t"
    assert cli_main(_args(tiny_suite, out, 3, "--workers", "2", "--test-suite", str(tiny_suite),
                          "--report-seeds", "1")) == 0
    tuned = load_ecu_settings(out / "ecu-tuned.toml")      # a complete, valid ECU configuration
    assert tuned.mass_estimator.enabled
    import json

    report = json.loads((out / "report.json").read_text())
    assert report["study"]["trials"]["complete"] == 3
    assert report["study"]["chosen"]["trial"] in {r["trial"] for r in report["study"]["trials_table"]}
    suites = report["evaluation"]["suites"]
    assert {"tiny", "paper"} <= set(suites)
    for suite in suites.values():
        for label in ("table-I", "tuned"):
            cfg = suite["configs"][label]
            assert {"none", "alqt"} <= set(cfg["modes"])
            assert cfg["targets"] and cfg["switch"]["runs"]
            for run in cfg["switch"]["runs"]:
                for change in run["changes"]:
                    assert change["delay_s"] is None or change["delay_s"] >= 0.0
    for name in ("pareto.png", "roads-tiny.png", "roads-paper.png", "switch-delays.png"):
        assert (out / name).stat().st_size > 10_000
    # the simulator takes the tuned file as it is
    assert cli_main(["simulate", "--scenario", "paper", "--controller", "alqt", "--ecu-config",
                     str(out / "ecu-tuned.toml")]) == 0


def test_a_second_start_without_resume_is_refused(tiny_suite, tmp_path, capsys):
    out = tmp_path / "t"
    assert cli_main(_args(tiny_suite, out, 1, "--workers", "1", "--no-report")) == 0
    assert cli_main(_args(tiny_suite, out, 2, "--workers", "1", "--no-report")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: ") and "--resume" in err[-1]
    assert cli_main(_args(tiny_suite, tmp_path / "none", 2, "--workers", "1", "--no-report", "--resume")) == 2
    assert cli_main(_args(tiny_suite, out, 2, "--workers", "1", "--no-report", "--resume", "--seeds", "2")) == 2
    assert "seeds" in capsys.readouterr().err
