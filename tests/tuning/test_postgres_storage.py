"""The shared storage the README offers for tuners on several machines, tested for real: a
PostgreSQL server (Debian's `postgresql` binaries) started by the test on 127.0.0.1 in a
temporary directory, as the `postgres` user when the test runs as root (initdb refuses root).
Skipped only where the server binaries are not installed; CI installs them."""

from __future__ import annotations

import glob
import json
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from antishuffle.apps.cli import main as cli_main

BIN = Path(sys.executable).parent
PG_BINS = sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(Path(p).parent.name))
pytestmark = pytest.mark.skipif(not PG_BINS or not Path(PG_BINS[-1], "postgres").exists(),
                                reason="PostgreSQL server binaries not installed (apt-get install postgresql)")
PASSWORD = "pg-test-secret-4711"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def postgres_url():
    pg = Path(PG_BINS[-1])
    root = Path(tempfile.mkdtemp(prefix="antishuffle-pg-"))
    as_user: list[str] = []
    if os.geteuid() == 0:
        user = pwd.getpwnam("postgres")
        os.chown(root, user.pw_uid, user.pw_gid)
        as_user = ["setpriv", f"--reuid={user.pw_uid}", f"--regid={user.pw_gid}", "--init-groups", "--"]
    data = root / "data"
    pwfile = root / "pw"
    pwfile.write_text(PASSWORD + "\n")
    if as_user:
        os.chown(pwfile, user.pw_uid, user.pw_gid)
    init = subprocess.run([*as_user, str(pg / "initdb"), "-D", str(data), "-U", "postgres", "--auth=md5",
                           "--no-sync", "-E", "UTF8", f"--pwfile={pwfile}"], cwd=root, text=True, capture_output=True)
    pwfile.unlink()
    assert init.returncode == 0, init.stdout + init.stderr
    port = _free_port()
    log = open(root / "server.log", "w")
    server = subprocess.Popen([*as_user, str(pg / "postgres"), "-D", str(data), "-h", "127.0.0.1", "-p", str(port),
                               "-k", str(root), "-F", "-c", "max_connections=60"],
                              stdout=log, stderr=subprocess.STDOUT, cwd=root)
    url = f"postgresql+psycopg://postgres:{PASSWORD}@127.0.0.1:{port}/postgres"
    try:
        import psycopg

        deadline = time.monotonic() + 60
        while True:
            try:
                psycopg.connect(f"host=127.0.0.1 port={port} user=postgres password={PASSWORD} dbname=postgres").close()
                break
            except psycopg.OperationalError:
                assert server.poll() is None, "postgres exited"
                assert time.monotonic() < deadline, "postgres did not accept connections"
                time.sleep(0.2)
        yield url
    finally:
        server.terminate()             # SIGTERM: smart shutdown, by pid
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(timeout=10)
        log.close()
        shutil.rmtree(root, ignore_errors=True)


def _args(tiny_suite, out: Path, url: str, trials: int, *extra: str) -> list[str]:
    return ["tune", "--suite", str(tiny_suite), "--trials", str(trials), "--seeds", "1", "--out", str(out),
            "--storage", url, "--study", "pg-test", "--no-progress", "--parallel", "2", "--workers", "1", *extra]


def test_a_tune_keeps_its_study_in_postgresql(postgres_url, tiny_suite, tmp_path, capsys):
    out = tmp_path / "t"
    assert cli_main(_args(tiny_suite, out, postgres_url, 3, "--report-seeds", "1", "--test-suite", "")) == 0
    study = optuna.load_study(study_name="pg-test", storage=postgres_url)
    assert len(study.get_trials(states=(TrialState.COMPLETE,))) == 3
    assert not (out / "study.journal").exists()
    # the password never reaches an artifact or the console
    printed = capsys.readouterr()
    for text in [printed.out, printed.err] + [p.read_text() for p in out.glob("*.json")] + \
            [p.read_text() for p in out.glob("*.toml")]:
        assert PASSWORD not in text
    assert json.loads((out / "report.json").read_text())["study"]["storage"].count("***") == 1


def test_two_tuners_share_one_study(postgres_url, tiny_suite, tmp_path):
    argv = [str(BIN / "antishuffle"), *_args(tiny_suite, tmp_path / "a", postgres_url, 9, "--resume", "--no-report")]
    other = [str(BIN / "antishuffle"), *_args(tiny_suite, tmp_path / "b", postgres_url, 9, "--resume", "--no-report")]
    a = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    b = subprocess.Popen(other, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out_a, _ = a.communicate(timeout=600)
    out_b, _ = b.communicate(timeout=600)
    assert a.returncode == 0, out_a
    assert b.returncode == 0, out_b
    study = optuna.load_study(study_name="pg-test", storage=postgres_url)
    done = study.get_trials(states=(TrialState.COMPLETE,))
    # each stops once the study holds 9 finished trials; the last ones in flight may add a few
    assert 9 <= len(done) <= 9 + 2 * 2
    owners = {t.user_attrs["owner"] for t in done if t.number >= 3}
    assert {str(a.pid), str(b.pid)} <= {o.rpartition(":")[2] for o in owners}
    assert len({t.number for t in done}) == len(done)
