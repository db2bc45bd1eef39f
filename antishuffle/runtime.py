"""Process-wide runtime settings of the ECU and the simulator."""

from __future__ import annotations

from threadpoolctl import threadpool_limits


def limit_blas_threads() -> None:
    """One BLAS thread: on these machines a multi-threaded BLAS made an 8x8 matrix
    exponential 170x slower (docs/platform-notes.md).  Call before the first control step."""
    threadpool_limits(limits=1)
