"""`antishuffle calib` against a running `antishuffle ecu` process with calibration enabled;
`calib diff` on files; the ECU refusing writes without mutual TLS; the shipped configs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from calibration_helpers import client_config, ecu_config, free_port, write_json5

from antishuffle.apps import calib as calib_cli
from antishuffle.config.loader import ConfigError
from antishuffle.resources import config_file
from antishuffle.telemetry.session import load_config
from ecu.calibration.service import tls_file_overrides
from ecu.config import load_ecu_settings
from ecu.service_config import load_ecu_service_config

REPO = Path(__file__).resolve().parents[2]
CALIBRATION = REPO / "config" / "calibration"


def calib(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """``antishuffle calib ARGS`` as its own process."""
    return subprocess.run([sys.executable, "-m", "antishuffle.apps.cli", "calib", *args],
                          capture_output=True, text=True, timeout=timeout_s)


class Calib:
    """``antishuffle calib ARGS`` in this process (``calib_cli.main``: what the subcommand
    runs), its output captured; saves a process start per call."""

    def __init__(self, capsys) -> None:
        self._capsys = capsys

    def __call__(self, *args: str) -> subprocess.CompletedProcess:
        self._capsys.readouterr()
        code = calib_cli.main(list(args))
        out, err = self._capsys.readouterr()
        return subprocess.CompletedProcess(["calib", *args], code, out, err)


def service_config(tmp_path: Path, zenoh_config: Path, *, writes: bool = True) -> Path:
    path = tmp_path / "ecu-service.toml"
    path.write_text(f'''controller = "alqt"
ecu_config = "{config_file("ecu.toml")}"

[bus]
interface = "virtual"
channel = "calib-cli"

[task]
trigger = "frame"
time_base = "monotonic"

[calibration]
enabled = true
writes = {"true" if writes else "false"}
zenoh_config = "{zenoh_config}"
writer_cert_common_names = ["calib-writer"]
''')
    return path


def start_ecu(config: Path) -> tuple[subprocess.Popen, list[str]]:
    proc = subprocess.Popen([sys.executable, "-m", "ecu", "--config", str(config), "--no-telemetry"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    deadline = time.monotonic() + 60
    for line in proc.stdout:
        lines.append(line)
        if "ready" in line or time.monotonic() > deadline:
            break
    return proc, lines


def test_calib_commands_against_a_running_ecu(tmp_path, certs, capsys):
    calib = Calib(capsys)
    port = free_port()
    ecu_json5 = write_json5(tmp_path / "ecu.json5", ecu_config(certs, port))
    writer = str(write_json5(tmp_path / "writer.json5", client_config(certs, port, "calib-writer")))
    viewer = str(write_json5(tmp_path / "viewer.json5", client_config(certs, port, "calib-viewer")))
    proc, lines = start_ecu(service_config(tmp_path, ecu_json5))
    try:
        assert any("CALIBRATION WRITES ENABLED" in line and "calib-writer" in line for line in lines), lines
        got = calib("get", "regimes/wet/*", "--config", viewer)
        assert got.returncode == 0, got.stderr
        row = next(line for line in got.stdout.splitlines() if line.startswith("regimes/wet/R "))
        assert "0.04" in row and "1/(N m)^2" in row

        watch = subprocess.Popen([sys.executable, "-m", "antishuffle.apps.calib", "watch", "--count", "1",
                                  "--duration", "30", "--config", viewer],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert "watching" in watch.stderr.readline()
        done = calib("set", "regimes/wet/R", "0.4", "--config", writer, "--source", "test")
        assert done.returncode == 0, done.stderr
        assert "applied at cycle" in done.stdout and "regimes/wet/R: 0.04 -> 0.4 1/(N m)^2" in done.stdout
        watched, _ = watch.communicate(timeout=30)
        assert watch.returncode == 0 and "regimes/wet/R 0.04 -> 0.4 1/(N m)^2 (by calib-writer, test; change 1)" in watched

        bad = calib("set", "regimes/wet/Q", "[[1, 2, 0], [2, 1, 0], [0, 0, 1]]", "--config", writer)
        assert bad.returncode == 1 and "rejected: regimes/wet/Q: must be positive semidefinite" in bad.stderr

        denied = calib("set", "regimes/wet/R", "4.0", "--config", viewer, "--timeout", "1")
        assert denied.returncode == 1 and "access control" in denied.stderr

        saved = tmp_path / "sets" / "wet-r04.toml"
        saved.parent.mkdir()
        assert calib("save", str(saved), "--config", viewer).returncode == 0
        assert calib("save", str(saved), "--config", viewer).returncode == 2          # exists
        assert calib("save", str(saved), "--config", viewer, "--force").returncode == 0
        assert load_ecu_settings(saved).regime("wet").input_weight[0, 0] == 0.4
        assert calib("diff", str(saved), "--config", viewer).returncode == 0   # = the live ECU

        diff = calib("diff", str(config_file("ecu.toml")), str(saved))
        assert diff.returncode == 1
        assert diff.stdout.splitlines() == [f"regimes/wet/R: 0.04 ({config_file('ecu.toml')}) -> 0.4 ({saved}) 1/(N m)^2"]

        restored = calib("load", str(config_file("ecu.toml")), "--config", writer)
        assert restored.returncode == 0 and "regimes/wet/R: 0.4 -> 0.04" in restored.stdout, restored.stderr
        got = calib("get", "regimes/wet/R", "--config", viewer, "--json")
        assert json.loads(got.stdout)["value"] == 0.04
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "stopped after" in out


def test_the_ecu_refuses_to_start_with_writes_on_a_plain_endpoint(tmp_path, certs):
    plain = write_json5(tmp_path / "plain.json5", ecu_config(certs, free_port(), tls=False))
    proc = subprocess.run([sys.executable, "-m", "antishuffle.apps.cli", "ecu", "--config",
                           str(service_config(tmp_path, plain)), "--no-telemetry", "--max-cycles", "1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "calibration writes need TLS on every endpoint" in proc.stderr


def test_antishuffle_calib_without_an_ecu_says_so(tmp_path, certs):
    writer = write_json5(tmp_path / "writer.json5", client_config(certs, free_port(), "calib-writer"))
    got = calib("get", "--config", str(writer))   # `antishuffle calib` as a user runs it
    assert got.returncode == 1 and "is the ECU running" in got.stderr


@pytest.mark.parametrize("value", ["[" * 20000 + "]" * 20000, "[1, 2", "NaN-ish"])
def test_a_value_that_is_not_json_is_one_line_before_any_connection(capsys, value):
    got = Calib(capsys)("set", "regimes/wet/F", value)
    assert got.returncode == 2 and got.stderr.count("\n") == 1 and "is not JSON" in got.stderr
    assert len(got.stderr) < 200


def test_calib_diff_of_a_binary_file_is_one_line(tmp_path):
    binary = tmp_path / "random.bin"
    binary.write_bytes(bytes(range(256)) * 12)
    got = calib("diff", str(binary), str(config_file("ecu.toml")))
    assert got.returncode == 2, got.stderr
    assert got.stderr == f"configuration error: {binary}: not UTF-8 text (byte 0x80 at offset 128); " \
                         "a TOML file is UTF-8: name the right file, or save it as UTF-8\n"


@pytest.mark.parametrize(("target", "words"), [
    ("adir", "{tmp}/adir is a folder: name the file, e.g. {tmp}/adir/calibration.toml"),    # was IsADirectoryError
    ("nodir/x.toml", "{tmp}/nodir is no folder (create it, or save elsewhere)"),       # was made silently
    ("exists.toml", "{tmp}/exists.toml exists (--force overwrites it)"),
])
def test_calib_save_refuses_a_target_it_cannot_take_before_asking_the_ecu(tmp_path, capsys, target, words):
    (tmp_path / "adir").mkdir()
    (tmp_path / "exists.toml").write_text("kept = true\n")
    nobody = tmp_path / "no-such-zenoh-config.json5"   # never read: the target is checked first
    got = Calib(capsys)("save", str(tmp_path / target), "--config", str(nobody))
    assert got.returncode == 2
    assert got.stderr == f"antishuffle calib: {words.format(tmp=tmp_path)}\n"
    assert not (tmp_path / "nodir").exists() and (tmp_path / "exists.toml").read_text() == "kept = true\n"


def test_shipped_calibration_configs_load(tmp_path, monkeypatch):
    cfg = load_ecu_service_config(CALIBRATION / "ecu-udp.toml")
    assert cfg.calibration.enabled and cfg.calibration.writes
    assert cfg.calibration.writer_cert_common_names == ("calib-writer",)
    assert cfg.calibration.config_path(CALIBRATION) == CALIBRATION / "ecu-mtls.json5"
    assert load_ecu_service_config(config_file("services", "ecu-virtual.toml")).calibration.enabled is False
    # The json5 files name the certificates where gen-test-certs puts them by default, under
    # the home directory: check them with a home holding test certificates.
    home = tmp_path / "home"
    monkeypatch.setenv("HOME", str(home))
    for name in ("ecu-mtls.json5", "writer-client.json5", "viewer-client.json5"):
        with pytest.raises(ConfigError, match=r"not found \(test certificates: scripts/gen-test-certs\)"):
            tls_file_overrides(CALIBRATION / name)
    made = subprocess.run([sys.executable, str(REPO / "scripts" / "gen-test-certs")], capture_output=True,
                          text=True, env={**os.environ, "HOME": str(home)})
    assert made.returncode == 0 and (home / ".config/antishuffle/certs/ecu-key.pem").is_file(), made.stderr
    for name in ("ecu-mtls.json5", "writer-client.json5", "viewer-client.json5"):
        overrides = tls_file_overrides(CALIBRATION / name)
        assert all(Path(v).is_relative_to(home) for v in overrides.values()), overrides
        assert all(Path(v).is_file() and Path(v).is_absolute() for v in overrides.values())
        config = load_config(CALIBRATION / name, overrides=overrides)
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
        assert json.loads(config.get_json("transport/link/tls/enable_mtls")) is True


@pytest.mark.parametrize("name", ["wet-tipins.toml"])
def test_shipped_calibration_scenario_loads(name):
    from plant_sim.scenario import load_scenario

    assert load_scenario(CALIBRATION / name).duration_s == 60.0
