"""Frame logs are complete and readable on every exit path: SIGINT, SIGTERM, an exception,
the end of the run; for the ECU, the plant and ``antishuffle record``, in each format.

A log is complete when ``load_log`` reads it without ``LogReadError`` (which checks the BLF
header was written by ``stop()``, the ASC trigger block was ended, no line is cut) and it
holds every frame the process saw.
"""

from __future__ import annotations

import importlib.util
import json
import signal
import subprocess
import threading
import time

import can
import pytest
from logs_helpers import GOLDEN_LOG, PYTHON, REPO, child_env
from netns_probe import NETNS_COMMAND, private_netns_problem

import antishuffle.apps.record as record_module
from antishuffle.bus import AscMode, load_database, open_bus
from antishuffle.apps.cli import main as cli_main
from antishuffle.timing import load_log

ECU_IDS = {0x120, 0x300}
INPUT_IDS = {0x100, 0x110, 0x111}
UDP_ECU = REPO / "config" / "services" / "ecu-udp.toml"

_netns_problem = private_netns_problem()
needs_netns = pytest.mark.skipif(_netns_problem is not None, reason=f"no private network namespace: {_netns_problem}")


def _run_in_netns(cases: list[dict]) -> dict:
    proc = subprocess.run([*NETNS_COMMAND, PYTHON, str(REPO / "tests" / "logs" / "netns_driver.py")],
                          input=json.dumps(cases), capture_output=True, text=True, timeout=180, env=child_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


# -- the ECU, as its own process on udp_multicast ----------------------------------------------

# SIGHUP and SIGQUIT end the ECU as SIGTERM does (by default they would kill it: no final frame,
# an unclosed log)
ECU_CASES = [(".blf", "SIGTERM"), (".asc", "SIGINT"), (".log", "SIGHUP"), (".trc", "SIGQUIT")]


def _ecu_config(directory, port: int):
    """The shipped udp_multicast ECU config on another port (the CLI has no --port)."""
    text = UDP_ECU.read_text().replace("port = 43113", f"port = {port}")
    text = text.replace('ecu_config = "../ecu.toml"', f'ecu_config = "{REPO / "config" / "ecu.toml"}"')
    assert f"port = {port}" in text and str(REPO) in text
    path = directory / f"ecu-udp-{port}.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def ecu_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("ecu-signals")
    cases = []
    for i, (suffix, sig) in enumerate(ECU_CASES):
        port = 43200 + i
        cases.append({"name": f"{sig}{suffix}", "group": "239.74.163.2", "port": port, "signal": sig,
                      "feed": "golden", "ready": "ready",
                      "cmd": [PYTHON, "-m", "ecu", "--config", str(_ecu_config(out, port)),
                              "--log", str(out / f"ecu-{i}{suffix}"), "--no-telemetry",
                              "--stats-json", str(out / f"stats-{i}.json")]})
    return out, _run_in_netns(cases)


@needs_netns
@pytest.mark.parametrize("index", range(len(ECU_CASES)), ids=[f"{s}{x}" for x, s in ECU_CASES])
def test_the_ecu_log_is_complete_after_a_signal(ecu_runs, index):
    out, runs = ecu_runs
    suffix, sig = ECU_CASES[index]
    run = runs[f"{sig}{suffix}"]
    assert run["rc"] == 0, run["stderr"][-2000:]
    assert "ecu: stopped after" in run["stdout"]
    log = load_log(out / f"ecu-{index}{suffix}")              # raises if incomplete
    ids = [m.arbitration_id for m in log]
    stats = json.loads((out / f"stats-{index}.json").read_text())
    # every trigger the ECU ran a cycle on is in its log (udp_multicast may lose a datagram
    # under load: the log is compared with what the ECU saw, not with what was sent)
    assert ids.count(0x111) >= stats["cycles"] - stats["timer_cycles"] > 100
    assert run["frames_fed"] == 450 and 0.97 * 450 <= sum(i in INPUT_IDS for i in ids) <= 450
    # the ECU's own frames, each once (the udp echo is dropped): one per cycle, the ramp-out
    # frames of the stop and the final frame (Mode OFF, Active 0)
    own = [m for m in log if m.arbitration_id == 0x120]
    assert len(own) == stats["cycles"] + stats["stop_ramp_frames"] + 1
    assert ids.count(0x300) == stats["cycles"] // 5 + stats["status_on_fault"]   # every 100 ms, and on a new fault
    final = load_database().decode_message(0x120, bytes(own[-1].data), decode_choices=False)
    assert (final["TorqueComp"], final["Mode"], final["Active"]) == (0.0, AscMode.OFF, 0)
    assert run["ecu_frames_seen"] > 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT], ids=lambda s: s.name)
def test_the_ecu_log_is_complete_after_a_signal_without_any_input(tmp_path, sig):
    """No network namespace needed: on the virtual bus the ECU sees nothing and sends only
    its final frame, which its log must hold."""
    log = tmp_path / "ecu.blf"
    proc = subprocess.Popen([PYTHON, "-m", "ecu", "--interface", "virtual", "--log", str(log), "--no-telemetry"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env(), cwd=REPO)
    try:
        for line in proc.stdout:
            if "ready" in line:
                break
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    frames = load_log(log)
    assert [m.arbitration_id for m in frames] == [0x120]
    assert frames.messages[0].is_rx is False


class _BrokenSource:
    """A bus that delivers the golden log's input frames, then fails."""

    def __init__(self, frames: list[can.Message]) -> None:
        self._frames = iter(frames)
        self.sent: list[can.Message] = []

    def recv(self, timeout=None):
        try:
            msg = next(self._frames)
        except StopIteration:
            raise can.CanOperationError("the frame source broke") from None
        return can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id, data=msg.data,
                           is_extended_id=False)

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def shutdown(self):
        pass


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".trc", ".csv", ".db"])
def test_the_ecu_log_is_complete_after_an_exception(tmp_path, monkeypatch, suffix):
    import antishuffle.service_support as service_support

    inputs = [m for m in can.LogReader(str(GOLDEN_LOG)) if m.arbitration_id in INPUT_IDS][:60]
    source = _BrokenSource(inputs)

    def broken_bus(stack, cfg):
        stack.callback(source.shutdown)
        return source

    monkeypatch.setattr(service_support, "enter_bus", broken_bus)   # under the node's bus
    log = tmp_path / f"ecu{suffix}"
    with pytest.raises(can.CanOperationError, match="the frame source broke"):
        cli_main(["ecu", "--interface", "virtual", "--log", str(log), "--no-telemetry"])
    frames = load_log(log)
    received = [m for m in frames if m.arbitration_id in INPUT_IDS]
    own = [m for m in frames if m.arbitration_id == 0x120]
    assert len(received) == 60                                   # everything seen before the failure
    sent = [m for m in source.sent if m.arbitration_id == 0x120]
    assert len(own) == len(sent) and len(sent) >= 20 + 1                # + the stop's ramp-out and final
    modes = [str(load_database().decode_message(0x120, bytes(m.data))["Mode"]) for m in own]
    assert modes[-1] == "OFF" and set(modes[20:-1]) <= {"RAMP_OUT"}


# -- the plant --------------------------------------------------------------------------------

def test_the_plant_log_is_complete_after_sigint_and_sigterm(tmp_path):
    cases = {".blf": signal.SIGINT, ".asc": signal.SIGTERM}
    procs = {suffix: subprocess.Popen([PYTHON, "-m", "plant_sim", "--interface", "virtual", "--pacing", "realtime",
                                       "--log", str(tmp_path / f"plant{suffix}"), "--no-telemetry"],
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                      env=child_env(), cwd=REPO)
             for suffix in cases}
    results = {}
    try:
        for suffix, proc in procs.items():
            for line in proc.stdout:
                if line.startswith("plant: scenario"):
                    break
        time.sleep(0.6)                                          # ~30 cycles of frames
        for suffix, proc in procs.items():
            proc.send_signal(cases[suffix])
        for suffix, proc in procs.items():
            results[suffix] = proc.communicate(timeout=30)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
    for suffix, (out, err) in results.items():
        assert "Traceback" not in err, err
        cycles = int(out.split("plant: ")[-1].split(" cycles")[0])
        assert 5 <= cycles < 500
        frames = load_log(tmp_path / f"plant{suffix}")
        assert len(frames) == 3 * cycles                         # its three frames of every cycle
        assert {m.arbitration_id for m in frames} == INPUT_IDS


def test_the_plant_log_is_complete_after_an_exception(tmp_path, monkeypatch):
    import antishuffle.service_support as service_support

    class NoAnswer(_BrokenSource):
        def __init__(self):
            super().__init__([])

    source = NoAnswer()
    monkeypatch.setattr(service_support, "enter_bus", lambda stack, cfg: source)
    log = tmp_path / "plant.blf"
    with pytest.raises(can.CanOperationError):
        cli_main(["plant", "--interface", "virtual", "--pacing", "lockstep", "--log", str(log), "--no-telemetry"])
    frames = load_log(log)
    assert [m.arbitration_id for m in frames] == [0x110, 0x100, 0x111]   # the first cycle, sent


# -- antishuffle record -----------------------------------------------------------------------

def _record_in_process(monkeypatch, channel: str, args: list[str], frames: int, pace_s: float = 0.0):
    opened = threading.Event()
    real_open_bus = record_module.open_bus

    def open_and_tell(cfg, **options):
        bus = real_open_bus(cfg, **options)
        opened.set()
        return bus

    monkeypatch.setattr(record_module, "open_bus", open_and_tell)

    def send() -> None:
        with open_bus({"interface": "virtual", "channel": channel}) as bus:
            opened.wait(10.0)
            for k in range(frames):
                bus.send(can.Message(arbitration_id=0x111, data=bytes([k % 256] * 8), is_extended_id=False))
                if pace_s:
                    time.sleep(pace_s)

    sender = threading.Thread(target=send)
    sender.start()
    try:
        rc = cli_main(["record", "--interface", "virtual", "--channel", channel, *args])
    finally:
        opened.set()
        sender.join(10.0)
    return rc


def test_record_stops_after_count_with_the_file_complete(tmp_path, monkeypatch, capsys):
    path = tmp_path / "rec.blf"
    assert _record_in_process(monkeypatch, "rec-count", [str(path), "--count", "150"], frames=300) == 0
    captured = capsys.readouterr()
    assert len(load_log(path)) == 150
    assert "\rframes: 150" in captured.err                       # the counter line, last state
    assert "record: 150 frames" in captured.out and "(done)" in captured.out


def test_record_stops_after_its_duration(tmp_path, monkeypatch, capsys):
    path = tmp_path / "rec.asc"
    start = time.monotonic()
    assert _record_in_process(monkeypatch, "rec-duration", [str(path), "--duration", "0.6"], frames=100,
                              pace_s=0.002) == 0
    assert 0.5 < time.monotonic() - start < 5.0
    assert 0 < len(load_log(path)) <= 100


def test_mf4_without_its_extra_is_refused_before_anything_starts(tmp_path, capsys, monkeypatch):
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "asammdf" else find_spec(name, *a))
    with pytest.raises(SystemExit) as exited:
        cli_main(["ecu", "--log", str(tmp_path / "x.mf4"), "--no-telemetry"])
    assert exited.value.code == 2
    assert "MF4 needs asammdf: pip install 'antishuffle[mf4]'" in capsys.readouterr().err


def test_record_refuses_a_format_it_cannot_write(tmp_path, capsys):
    with pytest.raises(SystemExit) as exited:
        cli_main(["record", "--interface", "virtual", str(tmp_path / "x.xyz")])
    assert exited.value.code == 2
    assert "no writer for '.xyz'" in capsys.readouterr().err


@needs_netns
def test_record_is_complete_after_sigint_and_sigterm(tmp_path):
    cases = []
    for i, (suffix, sig) in enumerate([(".blf", "SIGINT"), (".log", "SIGTERM")]):
        group, port = "239.74.163.2", 43220 + i
        cases.append({"name": f"{sig}{suffix}", "group": group, "port": port, "signal": sig, "feed": 400,
                      "ready": "recording",
                      "cmd": [PYTHON, "-m", "antishuffle.apps.cli", "record", "--interface", "udp_multicast",
                              "--channel", group, "--port", str(port), str(tmp_path / f"rec{suffix}")]})
    runs = _run_in_netns(cases)
    for case in cases:
        run = runs[case["name"]]
        assert run["rc"] == 0, run["stderr"][-2000:]
        assert f"(on {case['signal']})" in run["stdout"]
        assert "frames: 400" in run["stderr"]                    # the updating counter line (\r read as \n)
        suffix = case["name"][len(case["signal"]):]
        frames = load_log(tmp_path / f"rec{suffix}")
        assert len(frames) == run["frames_fed"] == 400
        assert [bytes(m.data)[0] for m in frames] == [k % 256 for k in range(400)]


@needs_netns
def test_record_keeps_the_can_fd_frames_of_another_node(tmp_path):
    """The nodes speak classic CAN; a logger records what is on the bus.  Before, record
    opened udp_multicast classic and python-can dropped every FD frame unseen (100 of 200
    recorded, none of the FD ones)."""
    group, port = "239.74.163.2", 43230
    cases = [{"name": "fd", "group": group, "port": port, "signal": "SIGINT", "feed": "fd:200", "ready": "recording",
              "cmd": [PYTHON, "-m", "antishuffle.apps.cli", "record", "--interface", "udp_multicast",
                      "--channel", group, "--port", str(port), str(tmp_path / "rec.blf")]}]
    run = _run_in_netns(cases)["fd"]
    assert run["rc"] == 0, run["stderr"][-2000:]
    frames = load_log(tmp_path / "rec.blf")
    assert len(frames) == run["frames_fed"] == 200
    fd = [m for m in frames if m.is_fd]
    assert len(fd) == 100 and all(len(m.data) == 64 and m.bitrate_switch for m in fd)
    assert [bytes(m.data)[0] for m in frames] == [k % 256 for k in range(200)]
