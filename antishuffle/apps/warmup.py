"""``antishuffle warmup``: compile the numba kernels into their on-disk cache, at install time.

``make``, the Docker build, CI and the VM guest run it, so that no service compiles on its
start or at real-time priority (antishuffle.kernel_cache).

Compiles every kernel for the argument types the services use, runs one short closed loop
and one short bus run on them (the real call paths: a new type signature would otherwise
compile inside a loop), then writes the stamp the services check.  Run it again after
changing a kernel module or numba (``make`` does); it takes a second when nothing changed.
"""

from __future__ import annotations

import argparse
import sys
import time

from antishuffle import kernel_cache
from antishuffle.apps import closed_loop_kernel
from antishuffle.apps.bus_loop import run_over_bus
from antishuffle.apps.closed_loop import load_compiled_loop
from antishuffle.physics import _kernels as physics_kernels
from antishuffle.resources import config_file
from ecu import _kernels as ecu_kernels
from ecu.config import load_ecu_settings
from plant_sim.scenario import load_scenario

# what the ECU and the plant load, and the offline closed loop
KERNEL_MODULES = [ecu_kernels, physics_kernels, closed_loop_kernel]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")


def run(args: argparse.Namespace) -> int:
    if not physics_kernels.AVAILABLE:
        print("warmup: numba is not installed: nothing to compile (the reference backend runs)", file=sys.stderr)
        return 0
    if kernel_cache.cache_dir() is None:
        print(f"error: {kernel_cache.stale_reason(KERNEL_MODULES)}: set NUMBA_CACHE_DIR to a writable "
              "directory (the services must run with the same one)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    if kernel_cache.stale_reason(KERNEL_MODULES) is not None:
        kernel_cache.forget_cached_kernels(KERNEL_MODULES)   # a kernel embeds its callees
    physics_kernels.ensure_compiled()
    ecu_kernels.ensure_compiled()
    exercise_call_paths()
    path = kernel_cache.write_stamp(KERNEL_MODULES)
    if not args.quiet:
        print(f"warmup: kernels compiled and cached in {time.perf_counter() - t0:.1f} s ({path.parent})")
    return 0


def exercise_call_paths() -> None:
    """One short closed loop and one short bus run: every kernel with its real callers' types."""
    settings = load_ecu_settings(config_file("ecu.toml"))
    scenario = load_scenario("paper")
    short = scenario.__class__(**{**scenario.__dict__, "duration_s": 0.1})
    load_compiled_loop()
    run_over_bus(short, settings, "alqt", {"interface": "virtual", "channel": "antishuffle-warmup"})
