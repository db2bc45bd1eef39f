"""docker/: the compose file validates (Debian's docker-compose, no engine needed) and runs
the commands the VM test runs; the Dockerfile installs with the VM image's install step."""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCKER = REPO / "docker"
COMPOSE = DOCKER / "compose.yaml"


def _load(name: str, path: Path):
    loader = importlib.machinery.SourceFileLoader(name, str(path))
    spec = importlib.util.spec_from_loader(name, loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


guest = _load("vm_guest_run", REPO / "scripts/vm/guest_run.py")
vm_script = _load("vm_run_vm_test", REPO / "scripts/vm/run-vm-test")


def _yaml_to_json(text: str, compose_exe: str) -> dict:
    """docker-compose v1 prints YAML; the project has no YAML parser, docker-compose's own
    Python (its shebang) has one."""
    try:
        import yaml
    except ImportError:
        pass
    else:
        return yaml.safe_load(text)
    first = Path(compose_exe).read_bytes()[:200].split(b"\n", 1)[0].decode(errors="replace")
    interpreter = first[2:].strip().split() if first.startswith("#!") else []
    if not interpreter or "python" not in interpreter[-1]:
        pytest.skip(f"cannot read docker-compose's YAML output: no PyYAML and {compose_exe} is not a Python script")
    proc = subprocess.run([*interpreter, "-c", "import json, sys, yaml; json.dump(yaml.safe_load(sys.stdin), sys.stdout)"],
                          input=text, capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot read docker-compose's YAML output with {interpreter}: {proc.stderr.strip()[-200:]}")
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def compose() -> dict:
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip("docker-compose not installed (Debian: apt-get install -y docker-compose; no engine needed)")
    proc = subprocess.run([exe, "-f", str(COMPOSE), "config"], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, f"docker-compose config rejected {COMPOSE}:\n{proc.stderr}"
    return _yaml_to_json(proc.stdout, exe)


def test_services_and_profiles(compose):
    services = compose["services"]
    assert set(services) == {"ecu", "plant", "zenoh-router"}
    assert services["zenoh-router"].get("profiles") == ["telemetry"]
    assert "profiles" not in services["ecu"] and "profiles" not in services["plant"]


def test_host_network_and_read_only_config(compose):
    for name, service in compose["services"].items():
        assert service.get("network_mode") == "host", f"{name}: SocketCAN needs the host's network namespace"
        mounts = [v for v in service.get("volumes", []) if v.get("target") == "/app/config"]
        assert len(mounts) == 1, f"{name}: config/ mounted at /app/config once"
        mount = mounts[0]
        assert mount["type"] == "bind" and Path(mount["source"]) == REPO / "config"
        assert mount.get("read_only") is True, f"{name}: config must be mounted read-only"
        assert service["build"]["dockerfile"] == "docker/Dockerfile" and Path(service["build"]["context"]) == REPO


def test_commands_are_what_the_vm_test_runs(compose):
    services = compose["services"]
    assert services["ecu"]["command"] == guest.ECU_COMMAND
    assert services["plant"]["command"] == guest.PLANT_COMMAND
    assert services["ecu"]["command"][:4] == ["antishuffle", "ecu", "--config", "/app/config/services/ecu-socketcan.toml"]
    assert services["plant"]["command"][:4] == ["antishuffle", "plant", "--config",
                                                "/app/config/services/plant-socketcan.toml"]
    # everything the services read comes from the mounted config, everything they write goes to /app/out
    for name in ("ecu", "plant"):
        paths = [a for a in services[name]["command"] if a.startswith("/")]
        assert all(p.startswith(("/app/config/", "/app/out/")) for p in paths), paths
        assert any(v.get("target") == "/app/out" for v in services[name]["volumes"])
    assert services["ecu"]["healthcheck"]["test"] == ["CMD", *guest.ECU_HEALTHCHECK]
    assert services["plant"]["depends_on"] == {"ecu": {"condition": "service_healthy"}}
    assert services["ecu"].get("stop_signal", "SIGTERM") == "SIGTERM"


def _dockerfile() -> list[tuple[str, str]]:
    """(instruction, arguments) of docker/Dockerfile, continuation lines joined."""
    text = re.sub(r"\\\n", " ", (DOCKER / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            instruction, _, rest = line.partition(" ")
            out.append((instruction.upper(), rest.strip()))
    return out


def test_dockerfile_base_user_healthcheck_and_entry_point():
    steps = _dockerfile()
    first = [rest for inst, rest in steps if inst == "FROM"]
    assert len(first) == 1 and re.fullmatch(r"python:3\.11-slim(-\w+)?", first[0]), first
    users = [rest for inst, rest in steps if inst == "USER"]
    assert users and users[-1] not in ("root", "0"), "the services must not run as root"
    health = [rest for inst, rest in steps if inst == "HEALTHCHECK"]
    assert len(health) == 1
    assert json.loads(health[0].split(" CMD ", 1)[1]) == guest.ECU_HEALTHCHECK
    cmd = [json.loads(rest) for inst, rest in steps if inst == "CMD"]
    assert cmd == [["antishuffle", "ecu", "--config", "/app/config/services/ecu-socketcan.toml"]]


def test_dockerfile_installs_like_the_vm_image():
    steps = _dockerfile()
    runs = [rest for inst, rest in steps if inst == "RUN"]
    assert any(r.startswith("sh /src/docker/install.sh /src /opt/antishuffle") for r in runs), runs
    copied = set()
    for inst, rest in steps:
        if inst == "COPY" and rest.split()[-1].startswith("/src"):
            copied.update(rest.split()[:-1])
    assert copied == set(vm_script.PROJECT_PATHS) | {"docker/install.sh"}
    ignore = (REPO / ".dockerignore").read_text().splitlines()
    for inst, rest in steps:
        if inst == "COPY":
            for source in rest.split()[:-1]:
                assert f"!{source}" in ignore, f"{source} is copied but excluded from the build context"


def test_vm_guest_has_the_containers_environment():
    env = {}
    for inst, rest in _dockerfile():
        if inst == "ENV":
            env.update(pair.split("=", 1) for pair in rest.split())
    init = (REPO / "scripts/vm/guest-init").read_text()
    assert env["PATH"].startswith("/opt/antishuffle/bin:") and "PATH=/opt/antishuffle/bin:" in init
    assert f"NUMBA_CACHE_DIR={env['NUMBA_CACHE_DIR']}\n" in init


def test_shell_scripts_parse():
    for script in (DOCKER / "install.sh", DOCKER / "setup-vcan.sh", REPO / "scripts/vm/guest-init"):
        proc = subprocess.run(["sh", "-n", str(script)], capture_output=True, text=True)
        assert proc.returncode == 0, f"{script}: {proc.stderr}"


@pytest.mark.parametrize("bus, expected", [
    ('interface = "socketcan"\nchannel = "nosuchcan9"', "no network interface nosuchcan9"),
    ('interface = "udp_multicast"\nchannel = "239.74.163.2"', "only socketcan channels can be checked"),
])
def test_healthcheck_reports_why_unhealthy(tmp_path, bus, expected):
    config = tmp_path / "service.toml"
    config.write_text(f"[bus]\n{bus}\n")
    proc = subprocess.run([sys.executable, str(DOCKER / "healthcheck.py"), "--config", str(config), "ASC_TorqueComp"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert expected in proc.stderr and proc.stderr.startswith("unhealthy:")
