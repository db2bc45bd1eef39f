"""Process-wide runtime settings of the ECU and the simulator."""

from __future__ import annotations

import os

from threadpoolctl import threadpool_limits


def limit_blas_threads() -> None:
    """One BLAS thread: on these machines a multi-threaded BLAS made an 8x8 matrix
    exponential 170x slower (docs/platform-notes.md).  Call before the first control step."""
    threadpool_limits(limits=1)


def real_time_scheduling() -> bool:
    """Whether this thread runs under SCHED_FIFO or SCHED_RR (a service polls the bus at the
    end of its wait only then: under a fair scheduler the spin would spend its share)."""
    try:
        return os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR)
    except (AttributeError, OSError):   # not Linux
        return False


def apply_cpu_affinity(cpus: tuple[int, ...]) -> str:
    """Pin this thread (the service's loop; threads it starts later inherit it) to ``cpus``;
    empty leaves it free.  Returns a line for the log; never raises: a CPU this machine does
    not have leaves the thread free and says so."""
    if not cpus:
        return "cpu affinity: any CPU"
    try:
        os.sched_setaffinity(0, set(cpus))
    except (AttributeError, OSError, ValueError) as exc:
        return f"cpu affinity: {sorted(cpus)} not applied ({exc}); running on any CPU"
    return f"cpu affinity: CPU {', '.join(map(str, sorted(cpus)))}"
