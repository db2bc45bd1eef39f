"""The guest side of the VM test (scripts/vm/run-vm-test): run by guest-init as root,
with the guest's /usr/bin/python3 and the standard library only.

Creates vcan0 with docker/setup-vcan.sh (twice: it must be idempotent), then

* realtime, slower than real time by the factor the guest is slower than the host (its
  reference loop against the host's, measured by run-vm-test just before the boot, times
  ``REALTIME_MARGIN``): both services get ``--time-scale K``, so the 20 ms task's schedule
  holds on the emulated CPU (the functional checks are the same as on the host; the timing
  ones scale by K); starts can-utils ``candump -L vcan0`` as an independent logger (ready once a
  marker frame sent with ``cansend`` shows up in its log), starts the ECU with the ECU
  container's command and waits for its "ready" line, runs the containers' health check
  once, runs the plant with the plant container's command over the paper scenario, stops
  the ECU with SIGTERM (it sends a final frame and exits 0), and stops candump after an end
  marker has reached its log (so the final frame is in it);
* lockstep: the same two commands with ``--time-base frames`` / ``--pacing lockstep``,
  outputs under /app/out/lockstep/;
* player: the lockstep run's plant.blf (dated: start epoch + simulated time), converted to
  candump's format with python-can, played back onto vcan0 by can-utils ``canplayer`` at
  its own pace while ``candump -L`` logs it: outputs under /app/out/player/.

Everything goes to /app/out (the results disk, as in the containers): candump.log, the
services' files, ecu.out / plant.out / healthcheck.out (their output), guest-run.json.
Synchronization is on lines and frames, never on sleeps: imports take tens of seconds
under emulation.

``python3 guest_run.py --calibrate`` prints the seconds of a fixed numpy + Python
reference loop (the host runs the same, to measure how much slower the guest is).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

OUT = Path("/app/out")
SERVICES = "/app/config/services"
CHANNEL = "vcan0"

# The containers' commands: docker/compose.yaml runs exactly these (tests/test_docker_config.py
# checks that the two agree).
ECU_COMMAND = ["antishuffle", "ecu", "--config", f"{SERVICES}/ecu-socketcan.toml",
               "--stats-json", "/app/out/ecu-stats.json", "--log", "/app/out/ecu.blf"]
PLANT_COMMAND = ["antishuffle", "plant", "--config", f"{SERVICES}/plant-socketcan.toml",
                 "--scenario", "/app/config/scenarios/paper.toml", "--ecu-config", "/app/config/ecu.toml",
                 "--pacing", "realtime", "--json", "/app/out/metrics.json",
                 "--stats-json", "/app/out/plant-stats.json", "--log", "/app/out/plant.blf"]
ECU_HEALTHCHECK = ["python", "/app/healthcheck.py", "--config", f"{SERVICES}/ecu-socketcan.toml", "ASC_TorqueComp"]

MARKER_ID = "7FF"            # not in the DBC: the timing analysis reports it as an unknown id
START_MARKER, END_MARKER = "A5", "5A"
READY_TIMEOUT_S = 900.0     # under TCG: imports ~25 s; the kernels load from the warm-up's cache
PLANT_TIMEOUT_S = 900.0     # the plant's start and a run at its own pace (lockstep, canplayer)
STOP_TIMEOUT_S = 120.0
REALTIME_MARGIN = 1.5       # the guest's time scale: its measured slowdown times this (TCG is uneven)


def say(text: str) -> None:
    print(f"[vm] {text}", flush=True)


def uptime_s() -> float:
    return float(Path("/proc/uptime").read_text().split()[0])


def calibrate() -> float:
    """Seconds of a fixed loop of small numpy calls and Python arithmetic (best of 3): the
    kind of work of the 20 ms task, to compare the guest's speed with the host's."""
    import numpy as np

    best = float("inf")
    for _ in range(3):
        a = np.eye(8) * 2.0 + 0.01
        b = np.ones(8)
        start = time.perf_counter()
        for _ in range(2000):
            x = np.linalg.solve(a, b)
            a = a + 1e-9 * np.outer(x, x)
            b = b * 0.999 + 0.001 * sum(float(v) for v in x)
        best = min(best, time.perf_counter() - start)
    return best


class Service:
    """A process whose output goes to OUT/<name>.out and to the console, prefixed."""

    def __init__(self, name: str, command: list[str], out_dir: Path) -> None:
        self.name = name
        self.ready = threading.Event()
        self.started = time.monotonic()
        self._file = open(out_dir / f"{name}.out", "w")
        self.proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     bufsize=1, errors="replace")
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._file.write(line)
            self._file.flush()
            sys.stdout.write(f"[{self.name}] {line}")
            sys.stdout.flush()
            if "ready" in line:
                self.ready.set()

    def wait_ready(self, timeout_s: float) -> float:
        deadline = time.monotonic() + timeout_s
        while not self.ready.wait(0.5):
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited with {self.proc.returncode} before it was ready")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.name} not ready within {timeout_s} s")
        return round(time.monotonic() - self.started, 2)

    def wait(self, timeout_s: float) -> int:
        try:
            code = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise RuntimeError(f"{self.name} did not exit within {timeout_s} s (killed)")
        finally:
            self._reader.join(timeout=10)
            self._file.close()
        return code

    def stop(self, timeout_s: float) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.wait(timeout_s)


class Candump:
    """can-utils ``candump -L`` writing OUT/candump.log: the bus as an outside logger sees it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = open(path, "w")
        self.proc = subprocess.Popen(["candump", "-L", CHANNEL], stdout=self._file, stderr=subprocess.PIPE,
                                     text=True)

    def wait_marker(self, payload: str, timeout_s: float = 60.0) -> float:
        """Send marker frames with cansend until candump has logged one (it flushes every
        frame): then everything sent before is in the log, and candump is listening."""
        started = time.monotonic()
        needle = f" {MARKER_ID}#{payload}"
        while time.monotonic() - started < timeout_s:
            if self.proc.poll() is not None:
                raise RuntimeError(f"candump exited with {self.proc.returncode}: {self.proc.stderr.read()}")
            subprocess.run(["cansend", CHANNEL, f"{MARKER_ID}#{payload}"], check=True)
            if needle in self.path.read_text():
                return round(time.monotonic() - started, 2)
            time.sleep(0.2)  # the next marker attempt; the condition above is what is waited on
        raise RuntimeError(f"candump did not log the marker {MARKER_ID}#{payload} within {timeout_s} s")

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(timeout=30)
        self._file.close()
        return code


def stamps_in_delivery_order(channel: str) -> dict:
    """Make every logger's receive stamps on ``channel`` follow the order frames reach it.

    vcan stamps a frame on the sending CPU when it is queued (``netif_rx``, with the default
    ``net.core.netdev_tstamp_prequeue = 1``) and delivers it from that CPU's backlog later:
    frames sent on two vCPUs reached candump up to 10.7 ms "before" the frame logged ahead of
    them (2 of 4 recorded runs).  A real bus serializes frames on the wire.  Here every frame
    of ``channel`` goes through one CPU's backlog (receive packet steering to CPU 0, a FIFO)
    and is stamped when that CPU delivers it (prequeue off): stamps in delivery order, without
    touching where the services run."""
    steering = Path(f"/sys/class/net/{channel}/queues/rx-0/rps_cpus")
    prequeue = Path("/proc/sys/net/core/netdev_tstamp_prequeue")
    steering.write_text("1\n")
    prequeue.write_text("0\n")
    return {"rps_cpus": steering.read_text().strip(), "netdev_tstamp_prequeue": prequeue.read_text().strip()}


def scenario_duration_s() -> float:
    """Simulated seconds of the plant's scenario (PLANT_COMMAND's --scenario)."""
    path = PLANT_COMMAND[PLANT_COMMAND.index("--scenario") + 1]
    return float(tomllib.loads(Path(path).read_text())["duration_s"])


def in_dir(command: list[str], directory: Path) -> list[str]:
    """``command`` with its /app/out/... output paths moved into ``directory``."""
    return [str(directory / Path(a).name) if a.startswith(f"{OUT}/") else a for a in command]


def warmup_phase(out: Path) -> dict:
    """`antishuffle warmup`, as at install time on a new machine (the guest's CPU is not the
    host's: the kernels compile here, once, before any service starts)."""
    started = time.monotonic()
    proc = subprocess.run(["antishuffle", "warmup"], capture_output=True, text=True)
    (out / "warmup.out").write_text(proc.stdout + proc.stderr)
    say(f"warmup exited {proc.returncode}: {(proc.stdout + proc.stderr).strip()[-300:]}")
    return {"rc": proc.returncode, "s": round(time.monotonic() - started, 2)}


class Sleeper(threading.Thread):
    """A bare task on the realtime phase's dilated 20 ms schedule (absolute deadlines, as
    the plant's Ratekeeper), running beside the services: how late the guest wakes it up is
    the emulated machine's own timing, measured in the same run."""

    def __init__(self, period_s: float) -> None:
        super().__init__(daemon=True)
        self.period_s = period_s
        self.lateness_s: list[float] = []
        self.done = threading.Event()

    def run(self) -> None:
        deadline = time.monotonic() + self.period_s
        while not self.done.is_set():
            time.sleep(max(0.0, deadline - time.monotonic()))
            now = time.monotonic()
            self.lateness_s.append(now - deadline)
            deadline = (now if now - deadline > self.period_s else deadline) + self.period_s

    def summary(self) -> dict:
        late = sorted(self.lateness_s)
        p99 = late[min(len(late) - 1, int(0.99 * len(late)))] if late else None
        return {"period_s": self.period_s, "wakeups": len(late),
                "lateness_p99_ms": None if p99 is None else round(p99 * 1e3, 3),
                "lateness_max_ms": round(late[-1] * 1e3, 3) if late else None,
                "stalls": sum(1 for x in late if x > self.period_s)}


def realtime_phase(out: Path, time_scale: float) -> dict:
    result: dict = {"time_scale": time_scale}
    scaled = ["--time-scale", f"{time_scale:g}"]
    t0 = time.monotonic()
    candump = Candump(out / "candump.log")
    result["candump_ready_s"] = candump.wait_marker(START_MARKER)
    ecu = Service("ecu", ECU_COMMAND + scaled, out)
    try:
        result["ecu_ready_s"] = ecu.wait_ready(READY_TIMEOUT_S)
        say("ECU ready; health check")
        started = time.monotonic()
        # the idle ECU sends on its own deadline: every 20 ms times the time scale
        health = subprocess.run(ECU_HEALTHCHECK + ["--timeout", f"{max(1.0, 3 * 0.02 * time_scale):g}"],
                                capture_output=True, text=True)
        (out / "healthcheck.out").write_text(health.stdout + health.stderr)
        result["healthcheck"] = {"rc": health.returncode, "s": round(time.monotonic() - started, 2),
                                 "output": (health.stdout + health.stderr).strip()}
        say(f"health check exited {health.returncode}: {result['healthcheck']['output']}")
        say("plant: paper scenario, realtime")
        sleeper = Sleeper(0.02 * time_scale)
        sleeper.start()
        plant = Service("plant", PLANT_COMMAND + scaled, out)
        try:
            # the scenario's seconds take K times longer here, and K follows the guest's speed
            result["plant_rc"] = plant.wait(PLANT_TIMEOUT_S + REALTIME_MARGIN * scenario_duration_s() * time_scale)
        finally:
            sleeper.done.set()
            result["sleeper"] = sleeper.summary()
        result["plant_s"] = round(time.monotonic() - plant.started, 2)
    finally:
        try:
            started = time.monotonic()
            result["ecu_rc"] = ecu.stop(STOP_TIMEOUT_S)
            result["ecu_stop_s"] = round(time.monotonic() - started, 2)
            # the end marker in the log: the ECU's final frame, sent before it, is there too
            result["candump_end_marker_s"] = candump.wait_marker(END_MARKER)
        finally:
            result["candump_rc"] = candump.stop()
    result["phase_s"] = round(time.monotonic() - t0, 2)
    result["ok"] = (result["plant_rc"] == 0 and result["ecu_rc"] == 0 and result["candump_rc"] == 0
                    and result["healthcheck"]["rc"] == 0)
    return result


def lockstep_phase(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    result: dict = {}
    t0 = time.monotonic()
    ecu = Service("ecu", in_dir(ECU_COMMAND, out) + ["--time-base", "frames"], out)
    try:
        result["ecu_ready_s"] = ecu.wait_ready(READY_TIMEOUT_S)
        plant = Service("plant", in_dir(PLANT_COMMAND, out) + ["--pacing", "lockstep"], out)
        result["plant_rc"] = plant.wait(PLANT_TIMEOUT_S)
        result["plant_s"] = round(time.monotonic() - plant.started, 2)
    finally:
        result["ecu_rc"] = ecu.stop(STOP_TIMEOUT_S)
    result["phase_s"] = round(time.monotonic() - t0, 2)
    result["ok"] = result["plant_rc"] == 0 and result["ecu_rc"] == 0
    return result


# python-can: a log file in candump's format (``(stamp) can0 123#DATA``)
_TO_CANDUMP = "import can, sys\nwith can.LogReader(sys.argv[1]) as r, can.Logger(sys.argv[2]) as w:\n" \
              "    [w.on_message_received(m) for m in r]\n"


def player_phase(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    result: dict = {}
    t0 = time.monotonic()
    played = out / "lockstep.log"
    subprocess.run(["/opt/antishuffle/bin/python", "-c", _TO_CANDUMP, str(OUT / "lockstep" / "plant.blf"),
                    str(played)], check=True)
    lines = [line for line in played.read_text().splitlines() if line.startswith("(")]
    interface = lines[0].split()[1]
    result["frames_in_file"] = len(lines)
    candump = Candump(out / "replayed.log")
    try:
        result["candump_ready_s"] = candump.wait_marker(START_MARKER)
        proc = subprocess.run(["canplayer", "-I", str(played), f"{CHANNEL}={interface}"], capture_output=True,
                              text=True, timeout=PLANT_TIMEOUT_S)
        result["canplayer_rc"] = proc.returncode
        result["canplayer_output"] = (proc.stdout + proc.stderr).strip()[-2000:]
        result["candump_end_marker_s"] = candump.wait_marker(END_MARKER)
    finally:
        result["candump_rc"] = candump.stop()
    result["phase_s"] = round(time.monotonic() - t0, 2)
    result["ok"] = result.get("canplayer_rc") == 0 and result["candump_rc"] == 0
    return result


def _text(command: list[str]) -> str:
    proc = subprocess.run(command, capture_output=True, text=True)
    return (proc.stdout + proc.stderr).strip()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--boot-uptime", type=float, help="the guest's uptime when init started")
    parser.add_argument("--calibrate", action="store_true", help="print the reference loop's seconds and exit")
    args = parser.parse_args(argv)
    if args.calibrate:
        print(json.dumps({"calibration_s": calibrate()}))
        return 0
    t0 = time.monotonic()
    report: dict = {"ok": False, "boot_uptime_s": args.boot_uptime, "kernel": platform.release(),
                    "python": platform.python_version(), "vcpus": os.cpu_count(),
                    "can_utils": _text(["dpkg-query", "-W", "-f", "${Version}", "can-utils"]), "errors": []}
    try:
        report["setup_vcan"] = []
        for _ in range(2):   # the second run finds vcan0 and must succeed too
            proc = subprocess.run(["sh", "/opt/vmtest/setup-vcan.sh", CHANNEL], capture_output=True, text=True)
            report["setup_vcan"].append({"rc": proc.returncode, "output": (proc.stdout + proc.stderr).strip()})
            say(f"setup-vcan.sh exited {proc.returncode}: {(proc.stdout + proc.stderr).strip()}")
        if any(step["rc"] for step in report["setup_vcan"]):
            raise RuntimeError("docker/setup-vcan.sh failed")
        report["stamps"] = stamps_in_delivery_order(CHANNEL)
        say(f"{CHANNEL}: stamped in delivery order {report['stamps']}")
        say("calibration loop")
        calib = subprocess.run(["/opt/antishuffle/bin/python", __file__, "--calibrate"], capture_output=True,
                               text=True, check=True)
        report["calibration_s"] = json.loads(calib.stdout)["calibration_s"]
        host = OUT / "host-calibration.json"
        report["host_calibration_s"] = json.loads(host.read_text())["calibration_s"] if host.exists() else None
        report["slowdown"] = (report["calibration_s"] / report["host_calibration_s"]
                              if report["host_calibration_s"] else None)
        report["time_scale"] = (max(1.0, math.ceil(report["slowdown"] * REALTIME_MARGIN))
                                if report["slowdown"] else 1.0)
        say(f"{report['slowdown'] or 0:.1f}x slower than the host: realtime at time scale {report['time_scale']:g}")
        say(f"calibration loop: {report['calibration_s']:.3f} s")
        say("warmup: compiling the kernels (install-time step)")
        report["warmup"] = warmup_phase(OUT)
        if report["warmup"]["rc"]:
            raise RuntimeError("antishuffle warmup failed")
        phases = (("realtime", lambda d: realtime_phase(d, report["time_scale"]), OUT),
                  ("lockstep", lockstep_phase, OUT / "lockstep"), ("player", player_phase, OUT / "player"))
        for name, phase, directory in phases:
            say(f"{name} phase")
            try:
                report[name] = phase(directory)
            except Exception as exc:     # record it, go on: the results disk is read either way
                report["errors"].append(f"{name}: {exc}")
                say(f"{name} phase failed: {exc}")
        report["vcan0"] = _text(["ip", "-details", "-statistics", "link", "show", CHANNEL])
        report["ok"] = not report["errors"] and all(report[p]["ok"] for p in ("realtime", "lockstep", "player"))
    except Exception as exc:
        report["errors"].append(str(exc))
        say(f"failed: {exc}")
    report["run_s"] = round(time.monotonic() - t0, 2)
    report["uptime_at_end_s"] = uptime_s()
    (OUT / "guest-run.json").write_text(json.dumps(report, indent=2) + "\n")
    say(f"done: {'ok' if report['ok'] else 'FAILED'} after {report['run_s']} s")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
