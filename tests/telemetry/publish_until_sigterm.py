"""Publish telemetry at 50 Hz until SIGTERM, then close the session and exit 0.

Run by test_telemetry_sigterm.py as ``python publish_until_sigterm.py PORT``.  It is the
pattern a service follows: signal -> stop flag; the loop notices it within one period;
``finally`` closes the session on every way out.  Prints ``READY`` once publishing and
``CLOSED <n> <signal>`` after the session is closed.
"""

from __future__ import annotations

import sys
import time

from antishuffle.telemetry.publisher import TelemetryPublisher
from antishuffle.telemetry.session import open_session, shipped_config
from antishuffle.shutdown import stop_on_signals

DT_S = 0.02


def main(argv: list[str]) -> int:
    port = int(argv[1])
    published = 0
    with stop_on_signals() as stop:
        session = open_session(shipped_config("peer-listen.json5"),
                               overrides={"listen/endpoints": [f"tcp/127.0.0.1:{port}"]})
        try:
            with TelemetryPublisher(session, streams=("ecu/status",)) as telemetry:
                print("READY", flush=True)
                t0 = time.monotonic()
                next_deadline = t0
                while not stop.is_set():
                    telemetry.publish_status(time.monotonic() - t0, {
                        "road_class": "dry", "slope_estimate": 30.0, "fault_flags": 0, "faults": [],
                        "overrun_count": 0, "cycles": published, "calibration_changes": 0,
                    })
                    published += 1
                    next_deadline += DT_S
                    stop.wait(max(0.0, next_deadline - time.monotonic()))
        finally:
            session.close()
            name = stop.signal.name if stop.signal is not None else "none"
            print(f"CLOSED {published} {name} closed={session.closed}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
