"""No secret in any artifact: with test certificates, an XCP secret and stray keys planted in a
copy of the checkout, the wheel, the sdist, the Docker build context and the VM image's
sources hold none of them, by name or by content (issue 12: the wheel carried the ECU's and
the writer's private keys)."""

from __future__ import annotations

import fnmatch
import importlib.machinery
import importlib.util
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest
from docker.utils.build import exclude_paths

REPO = Path(__file__).resolve().parents[1]
SECRET_NAMES = ("*.pem", "*.key", "*.p12", "*.pfx", "*.crt")
# built, not written out: this file ships in the sdist and must not itself match
PEM_PRIVATE_KEY = "PRIVATE KEY".encode() + b"-----"


def _load(name: str, path: Path):
    loader = importlib.machinery.SourceFileLoader(name, str(path))
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(name, loader))
    loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def planted(tmp_path_factory) -> tuple[Path, list[bytes]]:
    """A copy of the tracked tree with secrets where a user would leave them: the README's old
    walk-through's config/calibration/certs, the XCP secret config/xcp/xcp.key, a stray key."""
    root = tmp_path_factory.mktemp("checkout")
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    for name in filter(None, tracked.decode().split("\0")):
        if (REPO / name).is_file():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, root / name)
    subprocess.run([sys.executable, str(REPO / "scripts" / "gen-test-certs"), str(root / "config/calibration/certs")],
                   check=True, capture_output=True)
    subprocess.run([sys.executable, str(REPO / "scripts" / "gen-xcp-key"), str(root / "config/xcp/xcp.key")],
                   check=True, capture_output=True)
    stray = root / "ecu" / "calibration" / "backup-key.pem"
    shutil.copy2(root / "config/calibration/certs/ecu-key.pem", stray)
    secrets = [(root / "config/xcp/xcp.key").read_bytes().strip()]
    secrets += [p.read_bytes() for p in (root / "config/calibration/certs").glob("*-key.pem")]
    assert len(secrets) == 4 and all(PEM_PRIVATE_KEY in s for s in secrets[1:])
    return root, secrets


def _assert_clean(files: dict[str, bytes], secrets: list[bytes], what: str) -> None:
    assert files, f"{what}: nothing to search"
    named = [n for n in files if any(fnmatch.fnmatch(Path(n).name, p) for p in SECRET_NAMES) or "/certs/" in f"/{n}"]
    assert not named, f"{what} holds secret files: {named}"
    keyed = [n for n, data in files.items() if PEM_PRIVATE_KEY in data or any(s in data for s in secrets)]
    assert not keyed, f"{what} holds key material in {keyed}"


def test_the_wheel_and_the_sdist_hold_no_key(planted, tmp_path):
    root, secrets = planted
    proc = subprocess.run([sys.executable, "-m", "hatchling", "build", "-d", str(tmp_path)], cwd=root,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    [wheel] = tmp_path.glob("*.whl")
    [sdist] = tmp_path.glob("*.tar.gz")
    with zipfile.ZipFile(wheel) as z:
        files = {n: z.read(n) for n in z.namelist()}
    assert "antishuffle/_data/config/ecu.toml" in files and "antishuffle/_data/dbc/antishuffle.dbc" in files
    _assert_clean(files, secrets, wheel.name)
    with tarfile.open(sdist) as t:
        files = {m.name: t.extractfile(m).read() for m in t.getmembers() if m.isfile()}
    _assert_clean(files, secrets, sdist.name)


def test_the_docker_build_context_holds_no_key(planted):
    root, secrets = planted
    patterns = [line.strip() for line in (root / ".dockerignore").read_text().splitlines()
                if line.strip() and not line.startswith("#")]
    context = exclude_paths(str(root), patterns, dockerfile="docker/Dockerfile")
    files = {name: (root / name).read_bytes() for name in context if (root / name).is_file()}
    assert "config/ecu.toml" in files and "docker/install.sh" in files
    _assert_clean(files, secrets, "the Docker build context")


def test_the_vm_image_sources_hold_no_key(planted, tmp_path):
    root, secrets = planted
    vm = _load("run_vm_test", REPO / "scripts" / "vm" / "run-vm-test")
    vm.copy_project(tmp_path / "src", repo=root)
    shutil.copytree(root / "config", tmp_path / "app-config", ignore=vm.left_out)   # the image's /app/config
    files = {str(p.relative_to(tmp_path)): p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    assert "src/config/ecu.toml" in files and "app-config/ecu.toml" in files
    _assert_clean(files, secrets, "the VM image's sources")


def test_git_ignores_them_too(planted):
    root, _ = planted
    for name in ("config/calibration/certs/ecu-key.pem", "config/xcp/xcp.key"):
        proc = subprocess.run(["git", "check-ignore", "-q", "--no-index", name], cwd=REPO)
        assert proc.returncode == 0, f"git would add {name}"
