"""How loaded is this machine?  The one probe the realtime tests use to tell a timing failure
the machine caused (reported as an expected failure, with the figures) from one of ours."""

from __future__ import annotations

from pathlib import Path

# Realtime on a 2-core machine shared with other work: above this CPU pressure the plant
# and the ECU stall for tens of ms (tests/logs/test_timing_crossprocess.py measured it), and
# the realtime requirements are reported as expected failures with the figures, not passed.
LOADED_PRESSURE_PCT = 15.0


def cpu_pressure_avg10() -> float | None:
    """Share of the last 10 s in which some task waited for a CPU (Linux PSI), in percent."""
    try:
        some = Path("/proc/pressure/cpu").read_text().splitlines()[0]
    except OSError:
        return None
    return float(some.split("avg10=")[1].split()[0])
