"""The ECU and the plant on SocketCAN (vcan0) in a Debian bookworm VM under QEMU.

scripts/vm/run-vm-test builds (cached outside the checkout) and boots the VM, which runs the
containers' commands over the paper scenario, once in real time with can-utils ``candump``
logging the bus, once in lockstep; this module checks what it copied out: the metrics
against the offline run, the timing requirements on candump's log (written by can-utils,
not by the project), and the services' own statistics.

Real time needs a guest that keeps up: under QEMU's software emulation (TCG, no KVM) the
guest runs the project's kind of work 9-41x slower than the host, and the 20 ms task does
not fit in 20 ms there.  run-vm-test measures a fixed reference loop on the host just before
the boot; the guest runs the same loop, and runs the realtime phase that much slower than
real time (both services with ``--time-scale K``, K = its slowdown times a margin).  So the
functional checks are the same as on the host and always asserted: every period answered in
time and acted on, none on the demand torque alone, the metrics within 10 % of offline, the
envelope on every frame candump saw, no frame lost, the final frame.  The timing
requirements (at real time) are checked with ``timing_verdicts``: where the guest's
dilated figure exceeds one, its bound derived from the same run is the requirement times
K, and the verdict prints both.  The lockstep run (no wall clock) must match the offline run
at the bus's quantization whatever the speed.

Runs with CI=true or ANTISHUFFLE_VM_TEST=1 (5-9 minutes, both cores busy).  Needs
qemu-system-x86 and debootstrap (apt-get install -y qemu-system-x86 debootstrap) and, to build
the image, root; skipped otherwise.  ANTISHUFFLE_TEST_ARTIFACTS=DIR keeps the results;
ANTISHUFFLE_VM_RESULTS=DIR checks the results of an earlier ``run-vm-test --out DIR`` instead
of booting the VM again.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

import envelope_check
import timing_verdicts
from antishuffle.bus import AscMode, load_database
from antishuffle.apps.closed_loop import run_closed_loop
from antishuffle.apps.metrics import compute_metrics
from antishuffle.resources import config_file
from antishuffle.runtime import limit_blas_threads
from antishuffle.timing import analyze, decoded_frames, load_log
from ecu.config import load_ecu_settings
from plant_sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts/vm/run-vm-test"
GUEST_RUN = REPO / "scripts/vm/guest_run.py"

# The requirements on the bus (realtime run, while the plant drives the ECU):
PERIOD_MS = 20.0
CYCLE_P99_DEV_MS = 5.0      # |period - 20 ms| of ASC_TorqueComp and of its trigger, 99th percentile
LATENCY_P99_MS = 10.0       # ESC_WheelSpeedFront -> ASC_TorqueComp: the plant takes an answer only
                            # while half the period is left
REALTIME_REL = 0.10         # metrics vs offline: the transport delay acts inside the period
LOCKSTEP_REL = 0.03         # metrics vs offline: quantization only
CYCLES = 500                # the paper scenario: 10 s of 20 ms periods


def _problem() -> str | None:
    if os.environ.get("CI") != "true" and os.environ.get("ANTISHUFFLE_VM_TEST") != "1" \
            and not os.environ.get("ANTISHUFFLE_VM_RESULTS"):
        # 5-9 minutes with both cores busy emulating: it would also disturb timing tests run beside it
        return "takes 5-9 minutes on both cores: set ANTISHUFFLE_VM_TEST=1 to run it (CI=true runs it)"
    if not sys.platform.startswith("linux"):
        return "Linux only"
    missing = [tool for tool in ("qemu-system-x86_64", "debootstrap", "mke2fs", "debugfs") if shutil.which(tool) is None]
    if missing:
        return (f"not installed: {', '.join(missing)} "
                "(apt-get install -y qemu-system-x86 debootstrap e2fsprogs; .ci/run installs them)")
    return None


_problem_text = _problem()
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(_problem_text is not None, reason=f"no VM test here: {_problem_text}")]


def _load(name: str, path: Path):
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


service_helpers = _load("service_helpers", REPO / "tests/services/service_helpers.py")


@dataclass
class VmRun:
    out: Path
    summary: dict          # vm-run.json (host side)
    guest: dict            # guest-run.json (guest side)

    @property
    def slowdown(self) -> float:
        """Guest / host seconds of the reference loop, both measured for this run."""
        return self.guest["slowdown"]

    @property
    def time_scale(self) -> float:
        """How much slower than real time the realtime phase ran."""
        return self.guest["realtime"]["time_scale"]

    def baseline(self):
        return timing_verdicts.Baseline(
            f"time scale {self.time_scale:g} (the guest {self.slowdown:.1f}x slower than the host), a bare "
            f"sleeper on the guest's dilated schedule woke up {self.sleeper['lateness_p99_ms']:.0f} ms late (p99), "
            f"{self.sleeper['stalls']} stalls over a period, same run", self.time_scale, "x")

    @property
    def sleeper(self) -> dict:
        return self.guest["realtime"]["sleeper"]

    def derived(self, requirement_ms: float, wakeups: int = 2) -> float:
        """The requirement on the dilated schedule, plus what the guest's own wake-ups cost."""
        return requirement_ms * self.time_scale + wakeups * self.sleeper["lateness_p99_ms"]

    def json(self, name: str) -> dict:
        return json.loads((self.out / name).read_text())


@pytest.fixture(scope="module")
def vm(tmp_path_factory) -> VmRun:
    earlier = os.environ.get("ANTISHUFFLE_VM_RESULTS")
    if earlier:
        out = Path(earlier)
    else:
        out = tmp_path_factory.mktemp("vm") / "out"
        proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), "--no-install"],
                              capture_output=True, text=True, timeout=4500)
        log = proc.stdout + proc.stderr
        if proc.returncode == 77:
            pytest.skip(proc.stderr.strip().splitlines()[-1])
        artifacts = os.environ.get("ANTISHUFFLE_TEST_ARTIFACTS")
        if artifacts and out.exists():
            shutil.copytree(out, Path(artifacts) / "vm-vcan", dirs_exist_ok=True)
            (Path(artifacts) / "vm-vcan" / "run-vm-test.log").write_text(log)
        assert (out / "guest-run.json").exists(), f"run-vm-test exited {proc.returncode}, no results:\n{log[-5000:]}"
    guest = json.loads((out / "guest-run.json").read_text())
    assert guest.get("slowdown"), f"the guest measured no slowdown against the host: {guest.get('errors')}"
    return VmRun(out, json.loads((out / "vm-run.json").read_text()), guest)


@pytest.fixture(scope="module")
def offline():
    limit_blas_threads()
    settings = load_ecu_settings(config_file("ecu.toml"))
    trace = run_closed_loop(load_scenario("paper"), settings, "alqt")
    return {"controller": "alqt", "scenario": "paper", "segments": compute_metrics(trace, settings.regimes)}


@pytest.fixture(scope="module")
def bus_window(vm):
    """candump's frames while the plant ran: first ESC_WheelSpeedFront to one period after
    the last (before it the ECU idles in its safe state on its own timer)."""
    frames = load_log(vm.out / "candump.log")
    trigger = load_database().get_message_by_name("ESC_WheelSpeedFront").frame_id
    times = [m.timestamp for m in frames.messages if m.arbitration_id == trigger]
    assert len(times) == CYCLES, f"{len(times)} ESC_WheelSpeedFront frames in candump's log, expected {CYCLES}"
    window = [m for m in frames.messages if times[0] <= m.timestamp <= times[-1] + vm.time_scale * PERIOD_MS / 1e3]
    (vm.out / "timing.json").write_text(json.dumps(analyze(window).to_json(), indent=2, default=str) + "\n")
    artifacts = os.environ.get("ANTISHUFFLE_TEST_ARTIFACTS")
    if artifacts and not os.environ.get("ANTISHUFFLE_VM_RESULTS"):
        shutil.copy2(vm.out / "timing.json", Path(artifacts) / "vm-vcan" / "timing.json")
    return window


def test_vm_ran_the_containers_commands_on_vcan0(vm):
    g = vm.guest
    assert g["errors"] == [] and g["ok"], f"guest run failed: {g['errors']}"
    assert vm.summary["qemu_exit_code"] == 0
    # docker/setup-vcan.sh created vcan0, and is idempotent
    assert [s["rc"] for s in g["setup_vcan"]] == [0, 0]
    # vcan0's frames stamped on delivery through one backlog (docs/platform-notes.md)
    assert g["stamps"]["netdev_tstamp_prequeue"] == "0" and int(g["stamps"]["rps_cpus"], 16) == 1
    assert "created vcan0" in g["setup_vcan"][0]["output"] and "vcan0 exists" in g["setup_vcan"][1]["output"]
    # the containers' health check saw the ECU transmit
    assert g["realtime"]["healthcheck"]["rc"] == 0 and "healthy" in g["realtime"]["healthcheck"]["output"]
    for phase in ("realtime", "lockstep"):
        assert g[phase]["plant_rc"] == 0 and g[phase]["ecu_rc"] == 0, f"{phase}: {g[phase]}"
    assert g["realtime"]["candump_rc"] == 0
    for stats in (vm.json("plant-stats.json"), vm.json("lockstep/plant-stats.json")):
        assert stats["cycles"] == CYCLES


def test_ecu_sends_a_final_frame_on_sigterm(vm):
    frames = decoded_frames(vm.out / "candump.log", "ASC_TorqueComp")
    last_trigger = decoded_frames(vm.out / "candump.log", "ESC_WheelSpeedFront")[-1][0]
    t, last = frames[-1]
    assert t > last_trigger
    assert last["Mode"] == AscMode.OFF and last["TorqueComp"] == 0.0 and last["Active"] == 0


def test_lockstep_metrics_match_offline(vm, offline):
    stats = vm.json("lockstep/plant-stats.json")
    assert stats["answered"] == CYCLES and stats["unanswered"] == 0 and stats["fallback_cycles"] == 0
    service_helpers.assert_metrics_close(vm.json("lockstep/metrics.json"), offline, rel=LOCKSTEP_REL)


def test_realtime_metrics_match_offline(vm, offline):
    stats = vm.json("plant-stats.json")
    ecu = vm.json("ecu-stats.json")
    assert stats["cycles"] == CYCLES and stats["fallback_cycles"] == 0, (
        f"plant at time scale {vm.time_scale:g}: {stats['answered']} of {stats['cycles']} answered in time, "
        f"{stats['fallback_cycles']} on demand torque alone, {stats['late_cycles']} late periods")
    # every trigger ran an ECU cycle, and every cycle sends its answer
    assert ecu["cycles"] - ecu["timer_cycles"] == CYCLES, ecu
    service_helpers.assert_metrics_close(vm.json("metrics.json"), offline, rel=REALTIME_REL)
    # an answer later than its period is a timing figure: the guest's own stalls explain it
    stalls = timing_verdicts.Baseline("periods a bare sleeper on the guest stalled beyond its period, same run",
                                      vm.sleeper["stalls"], "")
    timing_verdicts.check_timing("VM plant periods without the answer in time", stats["unanswered"], unit="",
                                 requirement=0, baseline=stalls, derived=2 * vm.sleeper["stalls"])


def test_realtime_bus_as_candump_saw_it(vm, bus_window, settings):
    """What an independent logger saw: every frame in sequence (no loss, no corruption),
    stamps that never go back, every trigger answered, every compensation in the envelope."""
    report = analyze(bus_window).to_json()
    for name, m in report["messages"].items():
        if m["known"]:
            assert (m["counter_jumps"], m["crc_errors"], m["dlc_errors"]) == (0, 0, 0), f"{name}: {m}"
    assert report["damage"] == [], [d["text"] for d in report["damage"]]
    assert report["latency"]["triggers"] == CYCLES
    torque = [s["TorqueComp"] for _, s in decoded_frames(bus_window, "ASC_TorqueComp")]
    envelope_check.assert_envelope(torque, settings)


def test_realtime_timing_on_candump_log(vm, bus_window):
    """The real-time requirements; the guest ran K times slower than real time, so a figure
    above its requirement is excused up to K times it (and fails beyond)."""
    report = analyze(bus_window).to_json()
    k = vm.time_scale
    for message in ("ASC_TorqueComp", "ESC_WheelSpeedFront"):
        # the dilated schedule: the period is K x 20 ms; its deviation is compared in real-time terms
        p99_dev = _p99_dev_ms(bus_window, message, PERIOD_MS * k)
        timing_verdicts.check_timing(f"VM candump {message} p99 |T - {PERIOD_MS * k:g} ms| (time scale {k:g})",
                                     p99_dev, unit="ms", requirement=CYCLE_P99_DEV_MS, baseline=vm.baseline(),
                                     derived=CYCLE_P99_DEV_MS * k)
    lat = report["latency"]
    timing_verdicts.check_timing(f"VM candump trigger -> answer p99 (time scale {k:g})", lat["p99_ms"], unit="ms",
                                 requirement=LATENCY_P99_MS, baseline=vm.baseline(), derived=LATENCY_P99_MS * k)


def _p99_dev_ms(frames, message: str, period_ms: float) -> float:
    import numpy as np

    frame_id = load_database().get_message_by_name(message).frame_id
    t = np.array([m.timestamp for m in frames if m.arbitration_id == frame_id])
    return float(np.percentile(np.abs(np.diff(t) * 1e3 - period_ms), 99))


def test_realtime_ecu_statistics(vm):
    ecu = vm.json("ecu-stats.json")
    assert ecu["tx_errors"] == 0
    k = vm.time_scale
    timing_verdicts.check_timing(f"VM ECU overruns of its {PERIOD_MS * k:g} ms period", ecu["overruns"], unit="",
                                 requirement=0)
    timing_verdicts.check_timing(f"VM ECU RX->TX p99 (time scale {k:g})", ecu["rx_tx_latency_us"]["p99"] / 1e3,
                                 unit="ms", requirement=LATENCY_P99_MS, baseline=vm.baseline(),
                                 derived=vm.derived(LATENCY_P99_MS, wakeups=1))


def test_canplayer_plays_the_dated_lockstep_log(vm):
    """can-utils' canplayer accepts the lockstep log (start epoch + simulated time) in candump's
    format as python-can writes it, and plays it onto vcan0: candump logs the same frames,
    in the same order; played at canplayer's own pace, with its 20 ms between cycles."""
    player = vm.guest["player"]
    assert player["canplayer_rc"] == 0 and player["ok"], player
    source = load_log(vm.out / "player" / "lockstep.log")
    assert source.timestamps[0] > 1.6e9                      # a date, not 1970
    played = [m for m in load_log(vm.out / "player" / "replayed.log") if m.arbitration_id != 0x7FF]
    assert len(source) == player["frames_in_file"] == len(played)
    assert [(m.arbitration_id, bytes(m.data)) for m in source] == [(m.arbitration_id, bytes(m.data)) for m in played]
    mean = analyze(played).to_json()["messages"]["ESC_WheelSpeedFront"]["mean_period_ms"]
    timing_verdicts.check_timing("VM canplayer ESC_WheelSpeedFront |mean period - 20 ms|", abs(mean - PERIOD_MS),
                                 unit="ms", requirement=0.2, baseline=vm.baseline(), derived=0.2 * vm.slowdown)
