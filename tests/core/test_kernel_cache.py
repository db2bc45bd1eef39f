"""The warm-up stamp (antishuffle/kernel_cache.py): a service uses the compiled kernels only
when the warm-up built them for this numba, Python, CPU and these kernel sources."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types

import pytest

from antishuffle import kernel_cache
from antishuffle.physics import _kernels as phys
from antishuffle.resources import config_file

pytestmark = pytest.mark.skipif(not phys.AVAILABLE, reason="numba is not installed")


@pytest.fixture
def kernels(tmp_path, monkeypatch):
    """A stand-in kernel module (a file of its own) and an empty cache directory."""
    source = tmp_path / "fake_kernels.py"
    source.write_text("X = 1\n")
    module = types.ModuleType("fake_kernels")
    module.__file__ = str(source)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    # set first, so that monkeypatch restores the variable also after use_cached_kernels sets it
    monkeypatch.setenv(phys.BACKEND_ENV, "")
    monkeypatch.delenv(phys.BACKEND_ENV)
    return module


def test_without_a_warm_up_the_service_runs_the_reference_backend(kernels):
    assert "no warm-up stamp" in kernel_cache.stale_reason([kernels])
    line = kernel_cache.use_cached_kernels([kernels], "ecu")
    assert "reference backend" in line and "antishuffle warmup" in line
    assert os.environ[phys.BACKEND_ENV] == "reference"


def test_after_the_warm_up_the_cache_is_used_until_a_kernel_changes(kernels, monkeypatch):
    kernel_cache.write_stamp([kernels])
    assert kernel_cache.stale_reason([kernels]) is None
    assert "from the cache" in kernel_cache.use_cached_kernels([kernels], "ecu")
    assert phys.BACKEND_ENV not in os.environ
    source = kernels.__file__
    with open(source, "a") as f:
        f.write("Y = 2\n")
    assert "fake_kernels changed" in kernel_cache.stale_reason([kernels])


def test_a_stamp_for_another_cpu_or_numba_is_stale(kernels):
    path = kernel_cache.write_stamp([kernels])
    for key, value in (("cpu", "pentium"), ("numba", "0.1")):
        stamp = json.loads(path.read_text())
        good = stamp[key]
        stamp[key] = value
        path.write_text(json.dumps(stamp))
        assert key in kernel_cache.stale_reason([kernels])
        stamp[key] = good
        path.write_text(json.dumps(stamp))
    assert kernel_cache.stale_reason([kernels]) is None


def test_an_explicit_backend_choice_is_kept(kernels, monkeypatch):
    monkeypatch.setenv(phys.BACKEND_ENV, "fast")
    assert "ANTISHUFFLE_BACKEND" in kernel_cache.use_cached_kernels([kernels], "plant")
    assert os.environ[phys.BACKEND_ENV] == "fast"


def test_an_ecu_on_a_cold_cache_starts_without_compiling(tmp_path):
    """A new NUMBA_CACHE_DIR without the warm-up: the ECU says so, runs its cycles on the
    reference backend and compiles nothing (a compile would take 10-30 s)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cold")}
    env.pop(phys.BACKEND_ENV, None)
    stats = tmp_path / "stats.json"
    proc = subprocess.run([sys.executable, "-m", "ecu", "--config", str(config_file("services", "ecu-virtual.toml")),
                           "--time-base", "monotonic", "--no-telemetry", "--max-cycles", "3", "--stats-json", str(stats)],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "reference backend" in proc.stdout and "run `antishuffle warmup`" in proc.stdout
    summary = json.loads(stats.read_text())
    assert summary["cycles"] == 3 and summary["kernels_compiled_in_loop"] == 0
    assert not any((tmp_path / "cold").rglob("*.nbi"))     # nothing compiled into the cache


CALLER = """
from antishuffle.physics._kernels import jit
import callee

@jit
def caller(x):
    return callee.callee(x)
"""


def test_forgetting_the_cache_drops_a_kernel_compiled_with_an_old_callee(tmp_path):
    """numba keys a kernel's cache on its own file: a changed callee in another module is not
    seen (the cached caller still runs the old one), unless the warm-up forgets the cache."""
    (tmp_path / "caller.py").write_text(CALLER)
    run = [sys.executable, "-c", "import sys, caller; from antishuffle import kernel_cache; "
           "print(caller.caller(1.0)); sys.argv[1:] and kernel_cache.forget_cached_kernels([caller])"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path]),
           "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def result(*args: str) -> str:
        return subprocess.run(run + list(args), env=env, capture_output=True, text=True, check=True).stdout.strip()

    (tmp_path / "callee.py").write_text("from antishuffle.physics._kernels import jit\n"
                                        "@jit\ndef callee(x):\n    return x + 1.0\n")
    assert result() == "2.0"
    (tmp_path / "callee.py").write_text("from antishuffle.physics._kernels import jit\n"
                                        "@jit\ndef callee(x):\n    return x + 10.0\n")
    assert result("forget") == "2.0"      # the stale cached caller, as numba caches it
    assert result() == "11.0"             # forgotten: compiled anew with the new callee
