"""Show the telemetry live in a browser: rerun's web viewer, served from this machine.

Subscribes to the Zenoh telemetry (like ``antishuffle telemetry``), starts rerun's viewer
server (the ``rerun`` program of the ``rerun-sdk`` package: gRPC and the web viewer, both on
127.0.0.1, no network needed) and streams the samples into it, one plot per quantity with one
unit per plot: compensation torque, engine torque, acceleration, engine speed, wheel speed,
friction slope, step timing.  Open the printed URL in a browser on this machine.  Stops after
--duration S or on SIGINT/SIGTERM, and stops the viewer server with it.

rerun collects usage analytics unless told otherwise; this command runs it with a private,
throw-away configuration in which analytics are off.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from pathlib import Path

from antishuffle.shutdown import stop_on_signals
from antishuffle.telemetry.session import TelemetryConfigError, TelemetryConnectError, open_session, shipped_config
from antishuffle.telemetry.subscriber import SampleQueue, receive_loop, subscribe

DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876

COMPENSATION_COLOUR = (0, 150, 60)   # used by no other series (the browser test looks for it)
# plot -> (title with its unit, [(stream, field, series name, colour)])
PLOTS = {
    "compensation": ("compensation torque [N m]", [
        ("ecu/telemetry", "compensation_nm", "ECU command", COMPENSATION_COLOUR),
        ("plant/truth", "compensation_applied_nm", "applied by the EMS", (230, 120, 0))]),
    "engine_torque": ("engine torque [N m]", [
        ("ecu/telemetry", "demand_torque_nm", "driver demand", (30, 90, 200)),
        ("plant/truth", "engine_torque_nm", "effective", (200, 30, 30))]),
    "acceleration": ("vehicle acceleration [m/s^2]", [
        ("plant/truth", "accel_m_s2", "true", (120, 40, 160))]),
    "engine_speed": ("engine speed [rad/s]", [
        ("ecu/telemetry", "engine_speed_rad_s", "measured", (30, 90, 200)),
        ("ecu/telemetry", "est_engine_speed_rad_s", "Kalman estimate", (0, 160, 170)),
        ("plant/truth", "engine_speed_rad_s", "true", (60, 60, 60))]),
    "wheel_speed": ("driven-wheel speed [rad/s]", [
        ("ecu/telemetry", "wheel_speed_rad_s", "measured", (30, 90, 200)),
        ("ecu/telemetry", "est_wheel_speed_rad_s", "Kalman estimate", (0, 160, 170)),
        ("plant/truth", "wheel_speed_rad_s", "true", (60, 60, 60))]),
    "slope": ("friction-curve slope d mu / d s [1]", [
        ("ecu/telemetry", "slope_estimate", "RLS estimate", (200, 30, 30)),
        ("plant/truth", "true_slope", "true", (60, 60, 60))]),
    "timing": ("step timing [us]", [
        ("ecu/telemetry", "compute_time_us", "compute", (30, 90, 200)),
        ("ecu/telemetry", "rx_tx_latency_us", "RX -> TX", (170, 130, 0))]),
}


def _series_path(plot: str, name: str) -> str:
    return f"{plot}/{name.replace(' ', '_').replace('>', '').replace('-', '')}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", type=Path, default=None,
                        help="Zenoh JSON5 config (default: config/zenoh/client-connect.json5, tcp/127.0.0.1:7447)")
    parser.add_argument("--web-port", type=int, default=DEFAULT_WEB_PORT,
                        help=f"port of the web viewer on 127.0.0.1 (default {DEFAULT_WEB_PORT})")
    parser.add_argument("--grpc-port", type=int, default=DEFAULT_GRPC_PORT,
                        help=f"port of rerun's data server on 127.0.0.1 (default {DEFAULT_GRPC_PORT})")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    parser.add_argument("--memory-limit", default="512MB",
                        help="the viewer server keeps at most this much (oldest data dropped; default 512MB)")


def rerun_program() -> Path | None:
    """The ``rerun`` executable of the installed rerun-sdk (not whatever is on PATH)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        return None
    program = Path(next(iter(spec.submodule_search_locations))) / "rerun"
    return program if program.is_file() else None


def private_rerun_environment(root: Path) -> dict[str, str]:
    """Environment for rerun with its own configuration under ``root``: analytics off."""
    env = dict(os.environ, XDG_CONFIG_HOME=str(root / "config"), XDG_DATA_HOME=str(root / "data"),
               XDG_CACHE_HOME=str(root / "cache"))
    (root / "config" / "rerun").mkdir(parents=True, exist_ok=True)
    (root / "config" / "rerun" / "analytics.json").write_text(json.dumps({"analytics_enabled": False}))
    return env


def viewer_url(web_port: int, grpc_port: int) -> str:
    source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
    return f"http://127.0.0.1:{web_port}/?url={source}"


def _wait_for_port(port: int, process: subprocess.Popen, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and process.poll() is None:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


# How far a sample's t_s may disagree with its stream's clock (the plots' window: a sample
# further off could not be shown beside the others anyway), and the largest |t_s| taken at
# all (a Unix time is 1.8e9 s; at 1e11 s a double still resolves 20 us, and 1e300 s
# overflowed rerun's int64 nanoseconds).
WINDOW_S = 10.0   # each plot shows the last 10 s up to the time cursor
MAX_CLOCK_STEP_S = WINDOW_S
MAX_T_S = 1e11


class _Streamer:
    """Turns telemetry samples into rerun scalars on one timeline, seconds since the view's
    first sample.  Each stream keeps its publisher's own spacing (its ``t_s``), shifted onto the
    time of reception by the smallest delay seen so far: the ECU and the plant keep separate
    clocks, and reception times come in bursts on a loaded machine.

    A sample whose ``t_s`` is no time (not finite, beyond ``MAX_T_S``) or out of line with its
    stream is skipped and counted (``skipped``), so that one foreign sample neither stops the
    view nor moves the stream's clock: ahead of the stream by more than ``MAX_CLOCK_STEP_S``
    (it would pull the smallest delay, and every later sample, back by that much), or behind
    it by more. Behind it for ``MAX_CLOCK_STEP_S`` of reception without one sample in line is
    the publisher's clock restarting: the stream then follows its new clock."""

    def __init__(self, rr) -> None:
        self._rr = rr
        self._t0: float | None = None
        self._offset: dict[str, float] = {}
        self._behind: dict[str, tuple[float, float]] = {}   # stream -> (reception when it began, least delay)
        self._by_stream: dict[str, list[tuple[str, str]]] = {}
        for plot, (_, series) in PLOTS.items():
            for stream, field, name, colour in series:
                path = _series_path(plot, name)
                rr.log(path, rr.SeriesLines(colors=[colour], names=[name], widths=[2.0]), static=True)
                self._by_stream.setdefault(stream, []).append((field, path))
        self.count = 0
        self.skipped = 0

    def _skip(self, sample, why: str) -> None:
        if not self.skipped:  # said once; the count comes at the end
            print(f"antishuffle view: skipped a sample of {sample.key}: {why} (further ones counted)",
                  file=sys.stderr, flush=True)
        self.skipped += 1

    def _offset_of(self, stream: str, received_s: float, t_s: float) -> float | None:
        """The offset of ``stream``'s clock for a sample received at ``received_s`` (view
        time) with ``t_s``; None for a sample out of line with the stream."""
        delay = received_s - t_s
        offset = self._offset.get(stream)
        if offset is not None and delay > offset + MAX_CLOCK_STEP_S:   # behind the stream
            began, least = self._behind.get(stream, (received_s, delay))
            self._behind[stream] = (began, min(least, delay))
            if received_s - began < MAX_CLOCK_STEP_S:
                return None
            offset = least                                              # its clock restarted
        elif offset is not None and delay < offset - MAX_CLOCK_STEP_S:  # ahead of the stream
            return None
        self._behind.pop(stream, None)
        # the least-delayed sample so far estimates the publisher's clock offset best
        self._offset[stream] = offset = delay if offset is None else min(offset, delay)
        return offset

    def __call__(self, sample) -> None:
        if sample.error is not None or not isinstance(sample.data, dict):
            return
        stream = next((s for s in self._by_stream if sample.key.endswith("/" + s)), None)
        if stream is None:
            return
        t_s = sample.data.get("t_s")
        if not isinstance(t_s, (int, float)) or isinstance(t_s, bool):
            return
        if not (math.isfinite(t_s) and abs(t_s) <= MAX_T_S):
            self._skip(sample, f"t_s {t_s:g} is no time")
            return
        if self._t0 is None:
            self._t0 = sample.received_unix_s
        offset = self._offset_of(stream, sample.received_unix_s - self._t0, t_s)
        if offset is None:
            self._skip(sample, f"t_s {t_s:g} is more than {MAX_CLOCK_STEP_S:g} s out of line with the stream's clock")
            return
        self._rr.set_time("time", duration=t_s + offset)
        for field, path in self._by_stream[stream]:
            value = sample.data.get(field)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                self._rr.log(path, self._rr.Scalars(float(value)))
        self.count += 1


def blueprint(rrb):
    window = rrb.VisibleTimeRange("time", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-WINDOW_S),
                                  end=rrb.TimeRangeBoundary.cursor_relative())
    views = [rrb.TimeSeriesView(origin=f"/{plot}", name=title, time_ranges=[window],
                                plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop))
             for plot, (title, _) in PLOTS.items()]
    return rrb.Blueprint(rrb.Grid(*views, grid_columns=2), collapse_panels=True)


def run(args: argparse.Namespace) -> int:
    program = rerun_program()
    if program is None or importlib.util.find_spec("rerun") is None:
        print("antishuffle view: needs rerun-sdk: pip install 'antishuffle[view]'", file=sys.stderr)
        return 2
    config_path = args.config if args.config is not None else shipped_config("client-connect.json5")
    state = Path(tempfile.mkdtemp(prefix="antishuffle-view-"))
    env = private_rerun_environment(state)
    os.environ.update({k: env[k] for k in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME")})
    # imported here, not at the top: rerun-sdk is an optional extra, and the SDK must see the
    # private configuration (analytics off) from its first import on
    import rerun as rr
    import rerun.blueprint as rrb

    samples = SampleQueue()
    with stop_on_signals() as stop, contextlib.ExitStack() as stack:
        stack.callback(shutil.rmtree, state, ignore_errors=True)
        try:
            session = stack.enter_context(open_session(config_path))
        except (TelemetryConfigError, FileNotFoundError) as exc:
            print(f"antishuffle view: bad Zenoh config: {exc}", file=sys.stderr)
            return 2
        except TelemetryConnectError as exc:
            print(f"antishuffle view: {exc}\n(is the ECU or the router running?)", file=sys.stderr)
            return 1
        server_log = stack.enter_context(open(state / "rerun.log", "wb"))
        server = subprocess.Popen(
            [str(program), "--serve-web", "--bind", "127.0.0.1", "--port", str(args.grpc_port),
             "--web-viewer-port", str(args.web_port), "--server-memory-limit", args.memory_limit,
             "--hide-welcome-screen"],
            env=env, stdin=subprocess.DEVNULL, stdout=server_log, stderr=subprocess.STDOUT)

        def stop_server() -> None:
            if server.poll() is None:
                server.terminate()
                try:
                    server.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    server.kill()
                    server.wait()

        stack.callback(stop_server)
        if not (_wait_for_port(args.grpc_port, server, 15.0) and _wait_for_port(args.web_port, server, 15.0)):
            reason = (state / "rerun.log").read_text(errors="replace").strip().splitlines()[-1:]
            print(f"antishuffle view: the rerun viewer server did not start on 127.0.0.1:{args.grpc_port}/"
                  f"{args.web_port}{': ' + reason[0] if reason else ' (ports in use?)'}", file=sys.stderr)
            return 1
        rr.init("antishuffle", spawn=False)
        rr.connect_grpc(f"rerun+http://127.0.0.1:{args.grpc_port}/proxy")
        rr.send_blueprint(blueprint(rrb))
        stack.callback(rr.disconnect)
        streamer = _Streamer(rr)
        subscriber = subscribe(session, "antishuffle/**", samples)
        stack.callback(subscriber.undeclare)
        print(f"antishuffle view: open {viewer_url(args.web_port, args.grpc_port)}", flush=True)
        receive_loop(samples, [streamer], stop=stop, duration_s=args.duration)
    print(f"antishuffle view: {streamer.count} samples shown"
          + (f", {streamer.skipped} skipped (t_s no time or out of line with its stream)" if streamer.skipped else ""),
          file=sys.stderr)
    return 0
