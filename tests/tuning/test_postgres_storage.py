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

import pytest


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


def _tune(argv: list[str]) -> subprocess.CompletedProcess:
    """The tune in a process of its own: this test process may hold other tests' global
    SQLAlchemy hooks (pya2l's model registers a SQLite-only one on every engine)."""
    return subprocess.run([str(BIN / "antishuffle"), *argv], capture_output=True, text=True, timeout=900)


_READ_STUDY = """
import json, sys
import optuna
from optuna.trial import TrialState
optuna.logging.set_verbosity(optuna.logging.WARNING)
study = optuna.load_study(study_name=sys.argv[2], storage=sys.argv[1])
print(json.dumps([{"number": t.number, "owner": t.user_attrs.get("owner", "")}
                  for t in study.get_trials(states=(TrialState.COMPLETE,)) if "invalid" not in t.user_attrs]))
"""


def _complete_trials(url: str, study: str) -> list[dict]:
    """The study's finished trials, read in a process of its own (see ``_tune``)."""
    proc = subprocess.run([sys.executable, "-c", _READ_STUDY, url, study], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def test_a_tune_keeps_its_study_in_postgresql(postgres_url, tiny_suite, tmp_path):
    out = tmp_path / "t"
    proc = _tune(_args(tiny_suite, out, postgres_url, 3, "--report-seeds", "1", "--test-suite", ""))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert len(_complete_trials(postgres_url, "pg-test")) == 3
    assert not (out / "study.journal").exists()
    # the password never reaches an artifact or the console
    for text in [proc.stdout, proc.stderr] + [p.read_text() for p in out.glob("*.json")] + \
            [p.read_text() for p in out.glob("*.toml")]:
        assert PASSWORD not in text
    assert json.loads((out / "report.json").read_text())["study"]["storage"].count("***") == 1


def test_two_tuners_share_one_study(postgres_url, tiny_suite, tmp_path):
    study_args = ["--study", "pg-shared"]
    first = _tune(_args(tiny_suite, tmp_path / "a0", postgres_url, 1, "--no-report") + study_args)
    assert first.returncode == 0, first.stderr[-2000:]      # the study exists before the two meet it
    argv = [str(BIN / "antishuffle"), *_args(tiny_suite, tmp_path / "a", postgres_url, 9, "--resume", "--no-report"),
            *study_args]
    other = [str(BIN / "antishuffle"), *_args(tiny_suite, tmp_path / "b", postgres_url, 9, "--resume", "--no-report"),
             *study_args]
    a = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    b = subprocess.Popen(other, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out_a, _ = a.communicate(timeout=600)
    out_b, _ = b.communicate(timeout=600)
    assert a.returncode == 0, out_a
    assert b.returncode == 0, out_b
    done = _complete_trials(postgres_url, "pg-shared")
    # each stops once the study holds 9 finished trials; the last ones in flight may add a few
    assert 9 <= len(done) <= 9 + 2 * 2
    owners = {t["owner"] for t in done if t["number"] >= 1}
    assert {str(a.pid), str(b.pid)} <= {o.rpartition(":")[2] for o in owners}
    assert len({t["number"] for t in done}) == len(done)
