"""Resident memory of a running process, from Linux's ``/proc/<pid>/status``."""

from __future__ import annotations

from pathlib import Path

_FIELDS = {False: "VmRSS:", True: "VmHWM:"}


def rss_kib(pid: int, *, peak: bool = False) -> int | None:
    """The resident set of process ``pid`` now (``VmRSS``), or its peak so far (``VmHWM``
    with ``peak``), in KiB; None when the process is gone or /proc does not say."""
    field = _FIELDS[peak]
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None
