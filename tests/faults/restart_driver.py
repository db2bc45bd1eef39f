"""Run inside ``scripts/in-private-netns``: kill and restart the ECU or the plant mid-run.

    python restart_driver.py ecu|plant OUT_DIR

``ecu``: the plant runs the paper scenario in realtime; the ECU is killed (SIGKILL) 3 s in
and a new ECU process is started at once.  ``plant``: the plant is killed 3 s in and a new
plant runs the 3 s golden scenario.  Every process that is not killed stops normally.
Prints a JSON summary; the logs are in OUT_DIR.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from antishuffle.bus import require_loopback_only_namespace
from antishuffle.apps.crossprocess import _wait_ready
from antishuffle.resources import config_file

REPO = Path(__file__).resolve().parents[2]
KILL_AT_S = 3.0


def ecu_cmd(out: Path, tag: str) -> list[str]:
    return [sys.executable, "-m", "ecu", "--config", str(config_file("services", "ecu-udp.toml")),
            "--log", str(out / f"ecu-{tag}.blf"), "--stats-json", str(out / f"ecu-{tag}.json"), "--no-telemetry"]


def plant_cmd(out: Path, tag: str, scenario: str) -> list[str]:
    return [sys.executable, "-m", "plant_sim", "--config", str(config_file("services", "plant-udp.toml")),
            "--pacing", "realtime", "--scenario", scenario, "--log", str(out / f"plant-{tag}.blf"),
            "--stats-json", str(out / f"plant-{tag}.json"), "--no-telemetry"]


def start_ecu(out: Path, tag: str) -> subprocess.Popen:
    proc = subprocess.Popen(ecu_cmd(out, tag), stdout=subprocess.PIPE, text=True, bufsize=1)
    _wait_ready(proc, 120.0)
    return proc


def start_plant(out: Path, tag: str, scenario: str) -> subprocess.Popen:
    """Start a plant and return once it is sending (its "plant: scenario ..." line)."""
    proc = subprocess.Popen(plant_cmd(out, tag, scenario), stdout=subprocess.PIPE, text=True, bufsize=1)
    for line in proc.stdout:
        if line.startswith("plant: scenario"):
            break
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
    return proc


def main() -> int:
    require_loopback_only_namespace()
    which, out = sys.argv[1], Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"which": which}
    if which == "ecu":
        first = start_ecu(out, "1")
        plant = start_plant(out, "1", "paper")
        time.sleep(KILL_AT_S)
        first.kill()
        first.wait()
        summary["killed_at_s"] = KILL_AT_S
        second = start_ecu(out, "2")
        summary["plant_rc"] = plant.wait(timeout=120)
        second.send_signal(signal.SIGTERM)
        summary["ecu2_rc"] = second.wait(timeout=30)
    else:
        ecu = start_ecu(out, "1")
        first = start_plant(out, "1", "paper")
        time.sleep(KILL_AT_S)
        first.kill()
        first.wait()
        second = subprocess.run(plant_cmd(out, "2", str(REPO / "tests" / "data" / "golden-scenario.toml")),
                                stdout=subprocess.DEVNULL, timeout=120)
        summary["plant2_rc"] = second.returncode
        ecu.send_signal(signal.SIGTERM)
        summary["ecu_rc"] = ecu.wait(timeout=30)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
