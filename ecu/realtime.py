"""Optional real-time scheduling of the ECU process."""

from __future__ import annotations

import os


def apply_realtime_priority(priority: int) -> str:
    """Switch this process to SCHED_FIFO at ``priority`` (1-99); 0 leaves normal scheduling.

    Returns a line for the log; never raises: without the permission (CAP_SYS_NICE, or an
    RLIMIT_RTPRIO) the ECU runs on with normal scheduling and says so.
    """
    if priority <= 0:
        return "scheduling: normal (realtime_priority = 0)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return (f"scheduling: SCHED_FIFO priority {priority} not permitted (needs CAP_SYS_NICE or "
                f"an rtprio limit; in Docker: --cap-add SYS_NICE); running with normal scheduling")
    except OSError as exc:
        return f"scheduling: SCHED_FIFO priority {priority} failed ({exc}); running with normal scheduling"
    return f"scheduling: SCHED_FIFO priority {priority}"
