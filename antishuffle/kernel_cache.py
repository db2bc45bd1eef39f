"""Whether the compiled kernels are in numba's on-disk cache, without compiling anything.

Compiling the kernels takes 10-30 s; loading them from the cache a fraction of a second.
``antishuffle warmup`` (run by ``make``, the Docker build and CI) compiles them into the
cache and writes a stamp next to it: what numba keys its cache on (its version, Python's,
the CPU, each kernel module's modification time and size).  A service calls
``use_cached_kernels`` before it builds anything: with a stamp that matches, the kernels
load from the cache; without one, the process runs the readable reference backend (correct,
~30x slower per step, still well inside the 20 ms period) and says how to fix it: a service
never compiles on its start, nor at real-time priority.
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from types import ModuleType

from antishuffle.physics import _kernels as phys

try:
    import llvmlite.binding as llvm
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; stale_reason says so without it
    llvm = numba = None

STAMP_NAME = "antishuffle-kernels.json"


def cache_dir() -> Path | None:
    """Where numba keeps the kernels' cache (NUMBA_CACHE_DIR, else next to the modules);
    None when nothing can be cached here (a read-only install without NUMBA_CACHE_DIR)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    if not phys._CACHE:
        return None
    return Path(phys.__file__).resolve().parent / "__pycache__"


def stamp(modules: list[ModuleType]) -> dict:
    """What the cached machine code of ``modules`` was built for."""
    files = {}
    for module in modules:
        st = Path(module.__file__).resolve().stat()
        files[module.__name__] = [st.st_mtime_ns, st.st_size]
    return {"numba": numba.__version__, "python": f"{platform.python_implementation()} {platform.python_version()}",
            "cpu": llvm.get_host_cpu_name(), "cpu_features": llvm.get_host_cpu_features().flatten(),
            "modules": files}


def write_stamp(modules: list[ModuleType]) -> Path:
    directory = cache_dir()
    if directory is None:
        raise RuntimeError(f"{Path(phys.__file__).parent} is not writable: set NUMBA_CACHE_DIR to a writable "
                           "directory (the services must see the same one) and run the warm-up again")
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / STAMP_NAME
    path.write_text(json.dumps(stamp(modules), indent=1) + "\n")
    return path


def stale_reason(modules: list[ModuleType]) -> str | None:
    """None when the cache holds the kernels of ``modules`` as they are now, else why not."""
    if not phys.AVAILABLE:
        return "numba is not installed"
    directory = cache_dir()
    if directory is None:
        return f"{Path(phys.__file__).parent} is not writable and NUMBA_CACHE_DIR is not set"
    path = directory / STAMP_NAME
    try:
        written = json.loads(path.read_text())
    except (OSError, ValueError):
        return f"no warm-up stamp in {directory}"
    now = stamp(modules)
    for key in ("numba", "python", "cpu", "cpu_features"):
        if written.get(key) != now[key]:
            return f"built for another {key.replace('_', ' ')}"
    for name, file_stamp in now["modules"].items():
        if written.get("modules", {}).get(name) != file_stamp:
            return f"{name} changed since the warm-up"
    return None


def forget_cached_kernels(modules: list[ModuleType]) -> int:
    """Empty numba's on-disk index of every kernel in ``modules``; returns how many.

    numba keys a kernel's cache on its own module's file only, yet a kernel carries the
    kernels it calls from other modules compiled into it: after a change to
    physics/_kernels.py the cached ECU step would still run the old tyre.  The warm-up
    therefore starts from nothing whenever any kernel module changed since its stamp."""
    flushed = 0
    for module in modules:
        for obj in vars(module).values():
            cache = getattr(obj, "_cache", None)   # a numba dispatcher's cache (numba.core.caching)
            if hasattr(obj, "py_func") and hasattr(cache, "flush"):
                cache.flush()
                flushed += 1
    return flushed


def use_cached_kernels(modules: list[ModuleType], service: str) -> str:
    """Before a service builds its controller or plant: keep the compiled backend when its
    kernels are cached, else switch this process to the reference backend (unless
    ANTISHUFFLE_BACKEND chose one).  Returns the line to log."""
    chosen = os.environ.get(phys.BACKEND_ENV, "")
    if chosen:
        return f"{service}: backend {chosen} ({phys.BACKEND_ENV})"
    reason = stale_reason(modules)
    if reason is None:
        return f"{service}: compiled kernels from the cache in {cache_dir()}"
    os.environ[phys.BACKEND_ENV] = "reference"
    return (f"{service}: compiled kernels not built ({reason}): running the readable reference backend; "
            f"run `antishuffle warmup` (make does) to build them")


def compiled_signatures(modules: list[ModuleType]) -> int:
    """How many type signatures the kernels of ``modules`` have been compiled (or loaded) for
    in this process: a service reads it before and after its loop (no compilation inside)."""
    return sum(len(obj.signatures) for module in modules for obj in vars(module).values()
               if hasattr(obj, "signatures") and hasattr(obj, "py_func"))
