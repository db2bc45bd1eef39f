"""The optional telemetry hub of the containers (compose profile "telemetry").

    python /app/zenoh-router.py [CONFIG]        (default /app/config/zenoh/router.json5)

A router-mode Zenoh session from the project's own package (the same eclipse-zenoh as the
services), through antishuffle.telemetry.session: loopback only, no scouting.  Prints a
"ready" line once it listens; stops on SIGTERM/SIGINT.
"""

from __future__ import annotations

import sys

from antishuffle.shutdown import stop_on_signals
from antishuffle.telemetry.session import open_session

DEFAULT_CONFIG = "/app/config/zenoh/router.json5"


def main(argv: list[str]) -> int:
    path = argv[0] if argv else DEFAULT_CONFIG
    with stop_on_signals() as stop, open_session(path) as session:
        print(f"zenoh router {session.zenoh.zid()} from {path}; ready", flush=True)
        stop.wait()
    print("zenoh router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
