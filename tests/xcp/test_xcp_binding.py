"""The ECU's XCP memory over the calibration path, with pyxcp as the master, in-process:
XCP on UDP (127.0.0.1) and XCP on CAN (python-can's virtual bus).  The running-ECU tests are
in test_xcp_ecu.py."""

from __future__ import annotations

import math
import struct
import time

import can
import pytest
from xcp_helpers import CAL_PAG, DAQ, can_master, read_f64, udp_master, unlock, write_f64

from antishuffle.bus import load_database
from antishuffle.bus.dbc import xcp_frame_ids
from antishuffle.xcp.protocol import ErrorCode, XcpError
from antishuffle.xcp.transport import CAN_MAX_CTO, CAN_MAX_DTO, UDP_MAX_CTO, UDP_MAX_DTO, CanServer, UdpServer
from ecu.calibration.exchange import CalibrationExchange
from ecu.calibration.parameter_set import CalibrationSet
from ecu.xcp_binding import CalibrationMemory, EcuXcp, MeasurementImage
from ecu.xcp_layout import MEASUREMENT_BASE, calibration_layout, measurement_layout

import pyxcp.types as pyxcp_types  # noqa: E402 - in the test extras

SECRET = bytes(range(100, 132))


@pytest.fixture
def exchange(settings):
    return CalibrationExchange(CalibrationSet.from_settings(settings), writes_enabled=True)


@pytest.fixture
def cells(exchange):
    return {cell.key: cell for cell in calibration_layout(exchange.latest.parameters)}


def _xcp(exchange, writes=True):
    return EcuXcp(exchange, writes_enabled=writes, secret=SECRET, identification="antishuffle test",
                  a2l_name="antishuffle")


@pytest.fixture
def udp(exchange):
    xcp = _xcp(exchange)
    server = UdpServer(xcp.new_slave(UDP_MAX_CTO, UDP_MAX_DTO), "127.0.0.1", 0)
    server.start()
    xcp.add_server(server)
    yield xcp, server.address[1]
    xcp.close()


@pytest.fixture
def can_link(exchange):
    command_id, response_id = xcp_frame_ids(load_database())
    xcp = _xcp(exchange)
    server = CanServer(xcp.new_slave(CAN_MAX_CTO, CAN_MAX_DTO), can.Bus(interface="virtual", channel="xcp-binding"),
                       command_id=command_id, response_id=response_id, channel_label="virtual")
    server.start()
    xcp.add_server(server)
    master_bus = can.Bus(interface="virtual", channel="xcp-binding")
    yield xcp, master_bus, command_id, response_id
    xcp.close()
    master_bus.shutdown()


def _staged(exchange):
    update = exchange.take_update()
    return {} if update is None else {c.key: (c.old, c.new) for r in update.requests for c in r.changes}


def _error_code(exc_info) -> str:
    return str(exc_info.value.get_error_code())


def test_pyxcp_over_udp_reads_every_r_and_writes_through_the_calibration_path(udp, exchange, cells):
    xcp, port = udp
    with udp_master(port) as master:
        master.connect()
        for name in ("dry", "wet", "cobble"):
            assert read_f64(master, cells[f"regimes/{name}/R"].address) == exchange.latest.value(f"regimes/{name}/R")
        with pytest.raises(pyxcp_types.XcpResponseError) as locked:
            write_f64(master, cells["regimes/wet/R"].address, 0.4)
        assert "ACCESS_LOCKED" in _error_code(locked)
        unlock(master, SECRET, CAL_PAG)
        write_f64(master, cells["regimes/wet/R"].address, 0.4)
        assert read_f64(master, cells["regimes/wet/R"].address) == 0.4      # reads the staged set
        assert _staged(exchange) == {"regimes/wet/R": (0.04, 0.4)}
        with pytest.raises(pyxcp_types.XcpResponseError) as refused:
            write_f64(master, cells["regimes/wet/R"].address, -1.0)
        assert "OUT_OF_RANGE" in _error_code(refused)
        assert _staged(exchange) == {}
        assert read_f64(master, cells["regimes/wet/R"].address) == 0.4
        master.disconnect()
    assert xcp.refused_writes == 2


def test_pyxcp_over_can_writes_a_float64_in_two_downloads(can_link, exchange, cells):
    xcp, bus, command_id, response_id = can_link
    with can_master(bus, command_id, response_id) as master:
        master.connect()
        assert master.slaveProperties.maxCto == 8
        unlock(master, SECRET, CAL_PAG)
        address = cells["regimes/wet/R"].address
        assert read_f64(master, address) == 0.04
        write_f64(master, address, 0.4)                  # 6 + 2 bytes: applied once whole
        assert _staged(exchange) == {"regimes/wet/R": (0.04, 0.4)}
        with pytest.raises(pyxcp_types.XcpResponseError) as refused:
            write_f64(master, address, 2000.0)          # limits [1e-06, 1000]: the 2nd DOWNLOAD is refused
        assert "OUT_OF_RANGE" in _error_code(refused)
        horizon = cells["controller/horizon_steps"].address
        master.setMta(horizon)
        with pytest.raises(pyxcp_types.XcpResponseError) as refused:
            master.download(struct.pack("<I", 1000))    # N <= 100
        assert "OUT_OF_RANGE" in _error_code(refused)
        assert _staged(exchange) == {}
        master.setMta(horizon)
        master.download(struct.pack("<I", 30))
        assert _staged(exchange) == {"controller/horizon_steps": (25, 30)}
        master.disconnect()


def test_daq_over_udp_follows_the_cycles(udp, exchange):
    from pyxcp.daq_stim import DaqList, DaqOnlinePolicy

    xcp, port = udp
    signals = {cell.field: cell for cell in xcp.image.cells}

    class Collect(DaqOnlinePolicy):
        def initialize(self):
            self.rows = []

        def on_daq_list(self, daq_list, ts0, ts1, payload):
            self.rows.append(payload)

        def finalize(self):
            pass

    measurements = [("compensation_nm", signals["compensation_nm"].address, 0, "F32"),
                    ("seq", signals["seq"].address, 0, "U32")]
    policy = Collect([DaqList(name="torque", event_num=0, stim=False, enable_timestamps=True,
                              measurements=measurements, priority=0, prescaler=1)])
    with udp_master(port, policy=policy) as master:
        master.connect()
        unlock(master, SECRET, DAQ)
        policy.setup()
        policy.start()
        for cycle in range(40):
            xcp.on_cycle(cycle * 0.02, {"compensation_nm": 0.5 * cycle, "mode": "ACTIVE", "active": True})
            time.sleep(0.002)
        time.sleep(0.2)
        policy.stop()
        master.disconnect()
    names = [header[0] for header in policy.daq_lists[0].headers]
    rows = [dict(zip(names, row)) for row in policy.rows]
    assert len(rows) == 40
    assert [r["seq"] for r in rows] == list(range(40))
    assert all(r["compensation_nm"] == pytest.approx(0.5 * r["seq"]) for r in rows)


# -- the memory on its own ---------------------------------------------------------------------

@pytest.fixture
def memory(exchange, settings):
    image = MeasurementImage(measurement_layout([r.name for r in settings.regimes]))
    return CalibrationMemory(exchange, image, writes_enabled=True)


def _code(call) -> ErrorCode:
    with pytest.raises(XcpError) as exc_info:
        call()
    return exc_info.value.code


def test_measurements_are_read_only_and_gaps_unmapped(memory, cells):
    assert _code(lambda: memory.write(MEASUREMENT_BASE, 0, b"\x00", "t")) == ErrorCode.ERR_WRITE_PROTECTED
    horizon = cells["controller/horizon_steps"]          # ULONG: bytes 4..7 of its slot are padding
    assert _code(lambda: memory.write(horizon.address + 4, 0, b"\x00", "t")) == ErrorCode.ERR_ACCESS_DENIED
    assert _code(lambda: memory.write(0x10, 0, b"\x00", "t")) == ErrorCode.ERR_ACCESS_DENIED
    assert _code(lambda: memory.read(0x10, 0, 4)) == ErrorCode.ERR_ACCESS_DENIED
    assert _code(lambda: memory.read(horizon.address, 1, 4)) == ErrorCode.ERR_ACCESS_DENIED


def test_writes_disabled_are_write_protected(exchange, cells, settings):
    image = MeasurementImage(measurement_layout([r.name for r in settings.regimes]))
    read_only = CalibrationMemory(exchange, image, writes_enabled=False)
    address = cells["regimes/wet/R"].address
    assert _code(lambda: read_only.write(address, 0, struct.pack("<d", 0.4), "t")) == ErrorCode.ERR_WRITE_PROTECTED
    assert exchange.take_update() is None


def test_a_weight_is_its_upper_triangle_and_stays_a_diagonal(memory, exchange, cells):
    q = cells["regimes/wet/Q"]
    assert q.count == 6 and q.elements([10.0, 100.0, 200.0]) == [10.0, 0.0, 0.0, 100.0, 0.0, 200.0]
    memory.write(q.address + 3 * 8, 0, struct.pack("<d", 150.0), "t")           # m11 alone
    assert _staged(exchange) == {"regimes/wet/Q": ([10.0, 100.0, 200.0], [10.0, 150.0, 200.0])}
    memory.write(q.address + 1 * 8, 0, struct.pack("<d", 1.0), "t")             # m01 (= m10)
    new = exchange.latest.value("regimes/wet/Q")
    assert new == [[10.0, 1.0, 0.0], [1.0, 150.0, 0.0], [0.0, 0.0, 200.0]]
    assert _code(lambda: memory.write(q.address + 1 * 8, 0, struct.pack("<d", 1e5), "t")) == ErrorCode.ERR_OUT_OF_RANGE
    assert exchange.latest.value("regimes/wet/Q") == new                          # not PSD: nothing staged


def test_partial_bytes_wait_and_reads_show_the_values_in_force(memory, exchange, cells):
    address = cells["regimes/dry/R"].address
    data = struct.pack("<d", 0.016)
    memory.write(address, 0, data[:6], "t")
    assert exchange.take_update() is None                                         # not whole yet
    assert struct.unpack("<d", memory.read(address, 0, 8))[0] == 0.008
    memory.write(address + 6, 0, data[6:], "t")
    assert _staged(exchange) == {"regimes/dry/R": (0.008, 0.016)}
    memory.write(address, 0, data[:3], "t")
    memory.reset()                                                                # a new connection
    memory.write(address + 3, 0, data[3:], "t")
    assert exchange.take_update() is None                                         # the first 3 bytes are gone


def test_a_nan_or_an_impossible_set_is_refused(memory, exchange, cells):
    assert _code(lambda: memory.write(cells["regimes/wet/R"].address, 0, struct.pack("<d", math.nan), "t")) \
        == ErrorCode.ERR_OUT_OF_RANGE
    bounds = cells["rls/slope_bounds"]
    assert _code(lambda: memory.write(bounds.address, 0, struct.pack("<dd", 50.0, 10.0), "t")) \
        == ErrorCode.ERR_OUT_OF_RANGE
    assert exchange.take_update() is None


def test_the_measurement_image_holds_the_cycle(memory, settings):
    image = memory._image
    image.update(1.25, {"compensation_nm": 12.5, "slope_estimate": None, "regime": "wet", "mode": "SAFE",
                        "active": True, "fault_flags": 3})
    cells = {c.field: c for c in image.cells}

    def value(name):
        cell = cells[name]
        return struct.unpack(cell.format, memory.read(cell.address, 0, cell.size))[0]

    assert value("compensation_nm") == 12.5 and value("t_s") == 1.25 and value("seq") == 0
    assert math.isnan(value("slope_estimate"))
    assert value("regime") == 1 and value("mode") == 4 and value("active") == 1 and value("fault_flags") == 3
