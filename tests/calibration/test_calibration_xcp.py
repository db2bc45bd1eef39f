"""XCP on a running ECU, with pyxcp as the master, over UDP (127.0.0.1) and over CAN
(python-can's virtual bus, in-process): connect, unlock with the documented key, read R of
every regime, write a new wet R (applied at a cycle boundary, in the Zenoh change log),
out-of-limit writes refused with the XCP error code, DAQ of compensation_nm at 50 Hz equal to
the ASC_TorqueComp frames on the bus.  The ECU runs realtime (its own thread, frame-triggered
by the plant in another) with the Zenoh calibration read-only: every write comes over XCP and
goes through the one calibration exchange.  Last, the `antishuffle ecu` process with [xcp]
on, found at the addresses `antishuffle a2l` wrote."""

from __future__ import annotations

import contextlib
import json
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
import pyxcp.types as pyxcp_types
from calibration_helpers import client_config, ecu_config, free_port, write_json5
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
from xcp_helpers import CAL_PAG, DAQ, can_master, read_f64, udp_master, unlock, write_f64

from antishuffle.apps.calib import EcuLink
from antishuffle.bus import load_database
from antishuffle.bus.dbc import xcp_frame_ids
from antishuffle.telemetry.sink import NullPublisher
from antishuffle.xcp.seed_key import compute_key, load_secret, write_secret
from ecu.calibration.service import CHANGES_KEY, PARAMS_PREFIX, enter_calibration
from ecu.service import EcuService
from ecu.service_config import CalibrationSection, TaskSection, XcpCanSection, XcpSection, XcpUdpSection
from ecu.xcp_binding import XcpTelemetrySink, enter_xcp
from ecu.xcp_layout import calibration_layout
from plant_sim.scenario import load_scenario
from plant_sim.service import PlantService
from plant_sim.service_config import ActuatorSection, PacingSection

REPO = Path(__file__).resolve().parents[2]
TORQUE_LSB_NM = 0.05


@dataclass
class RunningEcu:
    service: EcuService
    exchange: Any
    udp_port: int
    can_channel: str
    command_id: int
    response_id: int
    secret: bytes
    cells: dict
    viewer: EcuLink
    changes: queue.SimpleQueue
    torque_frames: list            # (receive time, TorqueComp Nm) of every ASC_TorqueComp on the bus
    start_plant: Any


@pytest.fixture(scope="module")
def ecu(tmp_path_factory, certs, settings):
    work = tmp_path_factory.mktemp("xcp-ecu")
    key = work / "xcp.key"
    write_secret(key)
    zenoh_port = free_port()
    ecu_zenoh = write_json5(work / "ecu.json5", ecu_config(certs, zenoh_port))
    viewer_zenoh = write_json5(work / "viewer.json5", client_config(certs, zenoh_port, "calib-viewer"))
    channel = f"xcp-ecu-{id(work)}"
    bus_cfg = {"interface": "virtual", "channel": channel}
    database = load_database()
    torque = database.get_message_by_name("ASC_TorqueComp")
    with contextlib.ExitStack() as stack:
        calibration = enter_calibration(stack, CalibrationSection(enabled=True, zenoh_config=str(ecu_zenoh)), work,
                                        settings, other_writers=True)
        assert "read-only" in calibration.banner            # nobody writes over Zenoh here
        xcp = enter_xcp(stack, XcpSection(enabled=True, writes=True, key_file=str(key),
                                          udp=XcpUdpSection(port=0), can=XcpCanSection(enabled=True)),
                        work / "ecu-service.toml", calibration.exchange, bus_cfg)
        assert "XCP CALIBRATION WRITES ENABLED" in xcp.banner
        ecu_bus = can.Bus(**bus_cfg)
        stack.callback(ecu_bus.shutdown)
        service = EcuService(settings=settings, task=TaskSection(trigger="frame", time_base="monotonic"),
                             mode="alqt", bus=ecu_bus, telemetry=XcpTelemetrySink(NullPublisher(), xcp),
                             calibration=calibration.exchange)
        stop = threading.Event()
        ecu_thread = threading.Thread(target=service.run, args=(stop,), name="ecu", daemon=True)
        ecu_thread.start()
        stack.callback(ecu_thread.join, 5.0)
        stack.callback(stop.set)
        # an independent listener: every ASC_TorqueComp on the bus
        frames: list = []
        listener_bus = can.Bus(**bus_cfg)
        stack.callback(listener_bus.shutdown)
        listener_stop = threading.Event()

        def listen() -> None:
            while not listener_stop.is_set():
                msg = listener_bus.recv(0.05)
                if msg is not None and msg.arbitration_id == torque.frame_id:
                    frames.append((msg.timestamp, torque.decode(msg.data)["TorqueComp"]))

        listener = threading.Thread(target=listen, daemon=True)
        listener.start()
        stack.callback(listener.join, 2.0)
        stack.callback(listener_stop.set)
        # the plant, started by the test that needs it (realtime, paper scenario)
        plant_stop = threading.Event()
        stack.callback(plant_stop.set)

        def start_plant():
            plant_bus = can.Bus(**bus_cfg)
            stack.callback(plant_bus.shutdown)
            plant = PlantService(scenario=replace(load_scenario("paper"), duration_s=6.0),
                                 pacing=PacingSection(mode="realtime"), actuator=ActuatorSection(), bus=plant_bus,
                                 telemetry=NullPublisher(), record=False)
            thread = threading.Thread(target=plant.run, args=(plant_stop,), name="plant", daemon=True)
            thread.start()
            stack.callback(thread.join, 10.0)
            return thread

        viewer = stack.enter_context(contextlib.closing(EcuLink(viewer_zenoh, 2.0)))
        changes: queue.SimpleQueue = queue.SimpleQueue()
        subscriber = viewer.session.zenoh.declare_subscriber(
            CHANGES_KEY, lambda sample: changes.put(json.loads(sample.payload.to_bytes())))
        stack.callback(subscriber.undeclare)
        time.sleep(0.3)   # the subscription reaches the ECU
        command_id, response_id = xcp_frame_ids(database)
        udp = next(s for s in xcp.servers if hasattr(s, "address"))
        yield RunningEcu(service, calibration.exchange, udp.address[1], channel, command_id, response_id,
                         load_secret(key), {c.key: c for c in calibration_layout(calibration.exchange.latest.parameters)},
                         viewer, changes, frames, start_plant)


@contextlib.contextmanager
def masters(ecu: RunningEcu, **policies):
    """pyxcp masters over UDP and over CAN, connected."""
    with contextlib.ExitStack() as stack:
        bus = can.Bus(interface="virtual", channel=ecu.can_channel)
        stack.callback(bus.shutdown)
        over_udp = stack.enter_context(udp_master(ecu.udp_port, policy=policies.get("udp")))
        over_can = stack.enter_context(can_master(bus, ecu.command_id, ecu.response_id, policy=policies.get("can")))
        for master in (over_udp, over_can):
            master.connect()
        yield {"udp": over_udp, "can": over_can}
        for master in (over_udp, over_can):
            master.disconnect()


def _code(exc_info) -> str:
    return str(exc_info.value.get_error_code())


def test_both_transports_read_r_of_every_regime(ecu, settings):
    with masters(ecu) as by_transport:
        for transport, master in by_transport.items():
            assert master.slaveProperties.maxCto == (255 if transport == "udp" else 8)
            assert master.slaveProperties.maxDto == (1400 if transport == "udp" else 8)
            for regime in settings.regimes:
                key = f"regimes/{regime.name}/R"
                assert read_f64(master, ecu.cells[key].address) == ecu.exchange.running.value(key), transport
            status = master.getStatus()
            assert status.resourceProtectionStatus.calpag and status.resourceProtectionStatus.daq   # locked


def test_a_wet_r_written_over_udp_is_applied_at_a_cycle_boundary_and_in_the_zenoh_change_log(ecu):
    address = ecu.cells["regimes/wet/R"].address
    with masters(ecu) as by_transport:
        master = by_transport["udp"]
        with pytest.raises(pyxcp_types.XcpResponseError) as locked:
            write_f64(master, address, 0.4)
        assert "ACCESS_LOCKED" in _code(locked)
        assert not unlock(master, ecu.secret, CAL_PAG).calpag
        cycles_before = ecu.service.stats.cycles
        write_f64(master, address, 0.4)
        record = ecu.changes.get(timeout=5.0)
        assert {k: record[k] for k in ("key", "old", "new")} == {"key": "regimes/wet/R", "old": 0.04, "new": 0.4}
        assert record["source"].startswith("xcp/udp 127.0.0.1:") and record["writer"] == "xcp seed & key"
        assert cycles_before <= record["cycle"] <= ecu.service.stats.cycles    # at the start of a later cycle
        assert ecu.exchange.running.value("regimes/wet/R") == 0.4
        assert ecu.service.settings.regime("wet").input_weight[0, 0] == 0.4   # the controller runs on it
        assert read_f64(by_transport["can"], address) == 0.4                   # the other master sees it too
        [answer] = ecu.viewer.query(f"{PARAMS_PREFIX}/regimes/wet/R")
        assert answer["value"] == 0.4


def test_a_write_over_can_and_out_of_limit_writes_refused_on_both(ecu):
    with masters(ecu) as by_transport:
        for master in by_transport.values():
            unlock(master, ecu.secret, CAL_PAG)
        cobble = ecu.cells["regimes/cobble/R"].address
        write_f64(by_transport["can"], cobble, 0.2)                 # 6 + 2 bytes over CAN
        record = ecu.changes.get(timeout=5.0)
        assert (record["key"], record["new"]) == ("regimes/cobble/R", 0.2)
        assert record["source"].startswith("xcp/can")
        count = ecu.exchange.change_count
        wet = ecu.cells["regimes/wet/R"].address
        for transport, master in by_transport.items():
            for bad in (-1.0, 5000.0, float("nan")):
                with pytest.raises(pyxcp_types.XcpResponseError) as refused:
                    write_f64(master, wet, bad)
                assert "OUT_OF_RANGE" in _code(refused), (transport, bad)
            with pytest.raises(pyxcp_types.XcpResponseError) as protected:
                master.setMta(0x0002_0000)
                master.download(b"\x00")                           # a measurement
            assert "WRITE_PROTECTED" in _code(protected)
        time.sleep(0.2)
        assert ecu.exchange.change_count == count and ecu.changes.empty()
        assert ecu.exchange.running.value("regimes/wet/R") == 0.4


class _Collect(DaqOnlinePolicy):
    def initialize(self):
        self.rows = []

    def on_daq_list(self, daq_list, ts0, ts1, payload):
        self.rows.append((ts1, payload))

    def finalize(self):
        pass


def _daq_lists(ecu: RunningEcu, xcp_image_cells):
    cells = {cell.field: cell for cell in xcp_image_cells}
    measurements = [("compensation_nm", cells["compensation_nm"].address, 0, "F32"),
                    ("seq", cells["seq"].address, 0, "U32")]
    return [DaqList(name="torque", event_num=0, stim=False, enable_timestamps=True, measurements=measurements,
                    priority=0, prescaler=1)]


def _rows(policy: _Collect) -> list[dict]:
    names = [header[0] for header in policy.daq_lists[0].headers]
    return [dict(zip(names, payload), ts_ns=ts) for ts, payload in policy.rows]   # pyxcp scales to ns


def _matches_frames(values: np.ndarray, frames: np.ndarray) -> int | None:
    """The offset at which ``values`` (one per cycle) equal consecutive frame values within
    half a DBC step, or None."""
    for offset in range(0, len(frames) - len(values) + 1):
        if np.all(np.abs(frames[offset:offset + len(values)] - values) <= TORQUE_LSB_NM / 2 + 1e-4):
            return offset
    return None


def test_daq_of_compensation_at_50_hz_equals_the_torque_comp_frames(ecu, settings):
    from ecu.xcp_layout import measurement_layout

    signals = measurement_layout([r.name for r in settings.regimes])
    policies = {"udp": _Collect(_daq_lists(ecu, signals)), "can": _Collect(_daq_lists(ecu, signals))}
    with masters(ecu, **policies) as by_transport:
        for transport, master in by_transport.items():
            unlock(master, ecu.secret, DAQ)
            policies[transport].setup()
        for policy in policies.values():
            policy.start()
        plant = ecu.start_plant()                              # tip-in to 90 Nm at 0.3 s
        time.sleep(3.0)
        for policy in policies.values():
            policy.stop()
        plant.join(10.0)
    frames = np.array([value for _, value in ecu.torque_frames])
    for transport, policy in policies.items():
        rows = _rows(policy)
        seq = np.array([r["seq"] for r in rows])
        assert len(rows) > 100, (transport, len(rows))
        assert np.all(np.diff(seq) == 1), f"{transport}: DAQ lost cycles: {np.flatnonzero(np.diff(seq) != 1)}"
        period_ms = np.median(np.diff([r["ts_ns"] for r in rows])) / 1e6     # the ECU's DAQ timestamps
        assert period_ms == pytest.approx(20.0, abs=1.0), (transport, period_ms)      # 50 Hz
        values = np.array([r["compensation_nm"] for r in rows])
        assert np.ptp(values) > 5.0, f"{transport}: the tip-in is in the DAQ window"
        assert _matches_frames(values, frames) is not None, \
            f"{transport}: DAQ compensation_nm differs from ASC_TorqueComp on the bus"


def test_the_ecu_process_answers_at_the_addresses_of_its_a2l(tmp_path):
    """`antishuffle ecu` with [xcp] on (its own timer, no plant): pyxcp finds regimes.wet.R
    where `antishuffle a2l` put it, unlocks with pyxcp's own cond_unlock and a seed-and-key
    function (the README's way), writes; SIGTERM stops it cleanly."""
    import pya2l
    import pya2l.model as model

    key = tmp_path / "xcp.key"
    write_secret(key)
    port = free_port()
    config = tmp_path / "ecu-xcp.toml"
    config.write_text(f"""controller = "alqt"
ecu_config = "{REPO / 'config' / 'ecu.toml'}"
[bus]
interface = "virtual"
channel = "xcp-process"
[task]
trigger = "timer"
time_base = "monotonic"
[xcp]
enabled = true
writes = true
key_file = "xcp.key"
[xcp.udp]
port = {port}
""")
    a2l = tmp_path / "ecu.a2l"
    assert subprocess.run([sys.executable, "-m", "antishuffle.apps.cli", "a2l", "--config", str(config), "--out",
                           str(a2l)], capture_output=True, text=True).returncode == 0
    session = pya2l.import_a2l(str(a2l), in_memory=True, progress_bar=False, loglevel="ERROR")
    address = session.query(model.Characteristic).filter_by(name="regimes.wet.R").one().address
    proc = subprocess.Popen([sys.executable, "-m", "ecu", "--config", str(config), "--no-telemetry"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        banner = ""
        deadline = time.monotonic() + 60
        while "ready" not in banner and time.monotonic() < deadline:
            banner += proc.stdout.readline()
        assert f"XCP CALIBRATION WRITES ENABLED on udp 127.0.0.1:{port}" in banner, banner
        secret = load_secret(key)
        with udp_master(port, seed_n_key=lambda resource, seed: compute_key(secret, resource, seed)) as master:
            master.connect()
            master.cond_unlock("calpag")
            assert read_f64(master, address) == 0.04
            write_f64(master, address, 0.3)
            time.sleep(0.1)
            assert read_f64(master, address) == 0.3
            assert "ECU" in master.identifier(0)
            master.disconnect()
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "stopped after" in out


def test_the_a2l_has_every_parameter_the_running_ecu_lists(ecu, tmp_path):
    """What `antishuffle calib get` lists (the Zenoh query of the running ECU) is what the A2L
    describes, one CHARACTERISTIC per parameter at the address the ECU answers on."""
    import pya2l
    import pya2l.model as model

    listed = {p["key"] for p in ecu.viewer.query(f"{PARAMS_PREFIX}/**")}
    a2l = tmp_path / "ecu.a2l"
    assert subprocess.run([sys.executable, "-m", "antishuffle.apps.cli", "a2l", "--out", str(a2l)],
                          capture_output=True, text=True).returncode == 0
    session = pya2l.import_a2l(str(a2l), in_memory=True, progress_bar=False, loglevel="ERROR")
    described = {c.longIdentifier.split(":", 1)[0]: c.address for c in session.query(model.Characteristic).all()}
    assert sorted(listed - set(described)) == [], "parameters calib get lists that the A2L lacks"
    assert set(described) == listed
    assert all(described[key] == ecu.cells[key].address for key in listed)
