"""`antishuffle view` during a realtime run: Debian's headless Chromium, driven by selenium,
opens the printed URL (no network: every host name but 127.0.0.1 is unresolvable for the
browser), and the screenshot shows the compensation-torque curve.  The screenshot is kept in
$ANTISHUFFLE_TEST_ARTIFACTS (CI) for a person to look at."""

from __future__ import annotations

import dataclasses
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from selenium import webdriver
from selenium.webdriver.chrome.service import Service

from antishuffle.apps.bus_loop import run_over_bus
from antishuffle.telemetry.publisher import TelemetryPublisher
from antishuffle.telemetry.session import open_session
from antishuffle.apps.view import COMPENSATION_COLOUR, viewer_url
from plant_sim.scenario import load_scenario

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
COMMON = '"scouting": {"multicast": {"enabled": false}, "gossip": {"enabled": false}}'


def _free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _browser(width: int = 1600, height: int = 1000):
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.fail("the live-view test needs Debian's chromium and chromium-driver (apt-get install chromium "
                    "chromium-driver; .ci/run installs them)")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--enable-unsafe-swiftshader", f"--window-size={width},{height}",
                 f"--user-data-dir={tempfile.mkdtemp(prefix='chromium-')}",
                 # nothing but loopback: the viewer's optional lookups elsewhere fail at once, unsent
                 "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1"):
        options.add_argument(flag)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


def compensation_pixels(png: Path) -> tuple[int, int]:
    """(count, horizontal extent in px) of the pixels in the compensation curve's colour."""
    rgb = np.asarray(Image.open(png).convert("RGB")).astype(int)
    near = np.abs(rgb - np.array(COMPENSATION_COLOUR)).sum(axis=2) < 60
    xs = np.flatnonzero(near.any(axis=0))
    return int(near.sum()), int(xs.max() - xs.min()) if xs.size else 0


@pytest.mark.slow
def test_the_view_shows_the_compensation_curve_in_headless_chromium(settings, tmp_path):
    port = _free_port()
    listen = tmp_path / "listen.json5"
    listen.write_text('{"mode": "peer", "listen": {"endpoints": ["tcp/127.0.0.1:%d"]}, '
                      '"connect": {"endpoints": []}, %s}' % (port, COMMON))
    client = tmp_path / "client.json5"
    client.write_text('{"mode": "client", "connect": {"endpoints": ["tcp/127.0.0.1:%d"]}, '
                      '"listen": {"endpoints": []}, %s}' % (port, COMMON))
    web_port, grpc_port = _free_port(), _free_port()
    home_config = Path.home() / ".config" / "rerun"
    had_home_config = home_config.exists()
    scenario = dataclasses.replace(load_scenario("paper"), duration_s=6.0)
    artifacts = Path(os.environ.get("ANTISHUFFLE_TEST_ARTIFACTS", tmp_path))
    artifacts.mkdir(parents=True, exist_ok=True)
    shot = artifacts / "view-compensation.png"
    with open_session(listen) as session, TelemetryPublisher(session) as publisher:
        view = subprocess.Popen([sys.executable, "-m", "antishuffle.apps.cli", "view", "--config", str(client),
                                 "--web-port", str(web_port), "--grpc-port", str(grpc_port), "--duration", "150"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = view.stdout.readline()
            assert viewer_url(web_port, grpc_port) in line, line + view.stderr.read()
            deadline = time.monotonic() + 30
            while not publisher.has_subscribers("ecu/telemetry") and time.monotonic() < deadline:
                time.sleep(0.05)
            assert publisher.has_subscribers("ecu/telemetry"), "the view never subscribed"
            run = threading.Thread(target=run_over_bus, args=(scenario, settings, "alqt",
                                                              {"interface": "virtual", "channel": "view-test"}),
                                   kwargs=dict(pacing="realtime", ecu_telemetry=publisher, plant_telemetry=publisher),
                                   daemon=True)
            run.start()
            browser = _browser()
            try:
                browser.get(viewer_url(web_port, grpc_port))
                count, extent = 0, 0
                deadline = time.monotonic() + 120
                while time.monotonic() < deadline:
                    time.sleep(3.0)
                    browser.save_screenshot(str(shot))
                    count, extent = compensation_pixels(shot)
                    if count > 300 and extent > 200:
                        break
            finally:
                browser.quit()
            run.join(30)
        finally:
            view.terminate()
            _, err = view.communicate(timeout=30)
    assert view.returncode == 0, err
    assert count > 300 and extent > 200, (f"the compensation curve is not on the screenshot {shot}: "
                                          f"{count} px of its colour over {extent} px")
    assert had_home_config or not home_config.exists(), "rerun wrote its configuration into the home directory"
