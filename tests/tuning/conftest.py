"""Fixtures of the tuning and engine tests: a tiny suite, a real Dask cluster of separate
`dask scheduler` / `dask worker` processes on 127.0.0.1 (started and stopped by pid)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from antishuffle.resources import config_file
from antishuffle.apps.suites import generate, load_suite

BIN = Path(sys.executable).parent


def write_tiny_suite(directory: Path, name: str = "tiny", count: int = 2, seed: int = 7) -> Path:
    """A suite of ``count`` short scenarios (one or two tip-ins, ~3-7 s) from the train
    distributions, generated into ``directory``."""
    text = config_file("suites", "train.toml").read_text()
    text = (text.replace('name = "train"', f'name = "{name}"').replace("seed = 1301", f"seed = {seed}")
            .replace("count = 24", f"count = {count}").replace("cycles = [2, 4]", "cycles = [1, 2]")
            .replace('"../vehicle.toml"', f'"{config_file("vehicle.toml")}"')
            .replace('"../roads.toml"', f'"{config_file("roads.toml")}"'))
    path = directory / f"{name}.toml"
    path.write_text(text)
    generate(load_suite(path))
    return path


@pytest.fixture(scope="session")
def tiny_suite(tmp_path_factory) -> Path:
    return write_tiny_suite(tmp_path_factory.mktemp("suite"))


class DaskProcesses:
    """A `dask scheduler` and `dask worker` processes bound to 127.0.0.1."""

    def __init__(self, directory: Path, workers: int) -> None:
        self.directory = directory
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        scheduler_file = directory / "scheduler.json"
        self.log = open(directory / "dask.log", "w")
        self.scheduler = self._start([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                      "--no-dashboard", "--no-show", "--scheduler-file", str(scheduler_file)])
        deadline = time.monotonic() + 60
        while not scheduler_file.exists():
            if time.monotonic() > deadline or self.scheduler.poll() is not None:
                self.stop()
                raise RuntimeError(f"dask scheduler did not start: see {directory / 'dask.log'}")
            time.sleep(0.2)
        import json

        for _ in range(50):
            try:
                self.address = json.loads(scheduler_file.read_text())["address"]
                break
            except (ValueError, KeyError):
                time.sleep(0.1)
        for k in range(workers):
            self.add_worker(f"w{k}")
        self.wait_for_workers(workers)

    def _start(self, argv: list[str]) -> subprocess.Popen:
        proc = subprocess.Popen(argv, stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})
        self.procs.append(proc)
        return proc

    def add_worker(self, name: str) -> subprocess.Popen:
        proc = self._start([str(BIN / "dask"), "worker", self.address, "--name", name, "--nthreads", "1",
                            "--nworkers", "1", "--no-nanny", "--no-dashboard", "--host", "127.0.0.1",
                            "--local-directory", str(self.directory / name)])
        self.workers.append(proc)
        return proc

    def wait_for_workers(self, n: int, timeout_s: float = 120.0) -> None:
        from distributed import Client

        with Client(self.address, timeout="30s") as client:
            client.wait_for_workers(n, timeout=timeout_s)

    def kill(self, proc: subprocess.Popen) -> None:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)

    def stop(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        self.log.close()


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    procs = DaskProcesses(tmp_path_factory.mktemp("dask"), workers=2)
    try:
        yield procs
    finally:
        procs.stop()
