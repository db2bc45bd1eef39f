"""The DBC itself: it loads in cantools (strict) and canmatrix, and says what the
product needs (cycle times, senders, E2E, resolutions, priorities, enumerations)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import cantools
import canmatrix.formats
import pytest

from antishuffle.bus import dbc
from antishuffle.bus.codec import FrameStatus, MessageCodec
from antishuffle.bus.layout import FrameLayout
from antishuffle.bus.monitor import ReceiveMonitor
from antishuffle.bus.e2e import COUNTER_SIGNAL, CRC_SIGNAL, E2EConfig, check_layout, e2e_table
from antishuffle.bus.enums import TIMEOUT_FAULT_BY_MESSAGE, AscMode, FaultFlag, RoadClass

NODES = {"EMS", "ESC", "ASC", "CAL"}
MESSAGES = {
    # name: (sender, cycle time ms)
    "EMS_EngineData": ("EMS", 20),
    "ESC_WheelSpeedRear": ("ESC", 20),
    "ESC_WheelSpeedFront": ("ESC", 20),
    "ASC_TorqueComp": ("ASC", 20),
    "ASC_Status": ("ASC", 100),
}
XCP_FRAMES = {"XCP_Command": ("CAL", "CMD"), "XCP_Response": ("ASC", "RES")}


def test_loads_strict_in_cantools_from_the_repository_path():
    path = dbc.find_dbc_path()
    assert path == Path(__file__).resolve().parents[2] / "dbc" / "antishuffle.dbc"
    database = cantools.database.load_file(path, strict=True)
    assert {message.name for message in database.messages} == set(MESSAGES) | set(XCP_FRAMES)
    assert {node.name for node in database.nodes} == NODES


def test_package_data_is_searched_before_the_repository():
    package_data, repository = dbc.dbc_search_paths()
    package_dir = Path(dbc.__file__).resolve().parents[1]
    assert package_data == package_dir / "_data" / "dbc" / "antishuffle.dbc"
    assert repository == package_dir.parent / "dbc" / "antishuffle.dbc"


def test_find_dbc_path_takes_the_first_existing_file(tmp_path, monkeypatch):
    missing, present = tmp_path / "a" / "x.dbc", tmp_path / "x.dbc"
    present.write_text("")
    monkeypatch.setattr(dbc, "dbc_search_paths", lambda: (missing, present))
    assert dbc.find_dbc_path() == present
    monkeypatch.setattr(dbc, "dbc_search_paths", lambda: (missing,))
    with pytest.raises(FileNotFoundError, match="tried"):
        dbc.find_dbc_path()


def test_loads_in_canmatrix_with_the_same_frames():
    matrix = canmatrix.formats.loadp_flat(str(dbc.find_dbc_path()))
    database = dbc.load_database()
    assert {frame.name for frame in matrix.frames} == set(MESSAGES) | set(XCP_FRAMES)
    for frame in matrix.frames:
        message = database.get_message_by_name(frame.name)
        assert frame.arbitration_id.id == message.frame_id
        assert frame.size == message.length
        assert frame.cycle_time == (message.cycle_time or 0)
        assert frame.transmitters == message.senders
        assert {signal.name for signal in frame.signals} == {s.name for s in message.signals}
        if frame.name in XCP_FRAMES:
            assert frame.attributes["XcpRole"] == XCP_FRAMES[frame.name][1]
            assert "E2EProfile" not in frame.attributes
        else:
            assert frame.attributes["E2EProfile"] == "P01"


def test_cantools_dump_shows_every_message():
    result = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(dbc.find_dbc_path())],
        capture_output=True, text=True, timeout=60, check=True,
    )
    for name in [*MESSAGES, *XCP_FRAMES]:
        assert f"Name:           {name}" in result.stdout


def test_every_signal_message_is_classic_cyclic_and_e2e_protected(database):
    table = e2e_table(database)
    assert {m.name for m in dbc.signal_messages(database)} == set(MESSAGES)
    for message in dbc.signal_messages(database):
        sender, cycle_ms = MESSAGES[message.name]
        assert message.senders == [sender]
        assert message.receivers and message.receivers <= NODES - {sender}
        assert message.cycle_time == cycle_ms
        assert message.length == 8 and not message.is_extended_frame and not message.is_fd
        assert message.comment
        names = {signal.name for signal in message.signals}
        assert {CRC_SIGNAL, COUNTER_SIGNAL} <= names
        assert table[message.name].profile == "P01"
        for signal in message.signals:
            assert signal.comment, f"{message.name}.{signal.name} has no comment"
    data_ids = [config.data_id for config in table.values()]
    assert len(set(data_ids)) == len(data_ids) and all(data_ids)


def test_the_xcp_frames_are_transport_frames_of_lowest_priority(database):
    assert dbc.xcp_frame_ids(database) == (0x7F0, 0x7F1)
    highest_signal_id = max(m.frame_id for m in dbc.signal_messages(database))
    for name, (sender, role) in XCP_FRAMES.items():
        message = database.get_message_by_name(name)
        assert dbc.xcp_role(database, message) == role
        assert message.senders == [sender] and message.receivers == NODES & {"ASC", "CAL"} - {sender}
        assert message.length == 8 and not message.is_extended_frame and not message.cycle_time
        assert message.frame_id > highest_signal_id            # never delays a signal frame
        assert message.name not in e2e_table(database)
        assert message.comment and all(signal.comment for signal in message.signals)
        assert len(message.signals) == 1 and message.signals[0].start == 0   # the first XCP byte
    pid = database.get_message_by_name("XCP_Response").get_signal_by_name("XcpPid")
    assert {str(pid.choices[code]) for code in (0xFF, 0xFE)} == {"RES", "ERR"}
    command = database.get_message_by_name("XCP_Command").get_signal_by_name("XcpCommand")
    assert database.decode_message(0x7F0, bytes([0xF0]) + bytes(7)) == {"XcpCommand": "DOWNLOAD"}
    assert str(command.choices[0xFF]) == "CONNECT"


def test_data_ids_are_the_documented_ones(database):
    documented = {
        "EMS_EngineData": 0x0A01,
        "ESC_WheelSpeedRear": 0x0A02,
        "ESC_WheelSpeedFront": 0x0A03,
        "ASC_TorqueComp": 0x0A04,
        "ASC_Status": 0x0A05,
    }
    assert {name: config.data_id for name, config in e2e_table(database).items()} == documented
    for name, data_id in documented.items():
        assert f"data ID 0x{data_id:04X}" in database.get_message_by_name(name).comment


def test_priorities_inputs_above_status_and_rear_before_front(database):
    frame_id = {message.name: message.frame_id for message in database.messages}
    for name in ("EMS_EngineData", "ESC_WheelSpeedRear", "ESC_WheelSpeedFront"):
        assert frame_id[name] < frame_id["ASC_Status"]
    # rear is sent first in a cycle; its lower id keeps that order under arbitration
    assert frame_id["ESC_WheelSpeedRear"] < frame_id["ESC_WheelSpeedFront"]


def test_resolution_and_range_requirements(database):
    def signal(message_name, signal_name):
        return database.get_message_by_name(message_name).get_signal_by_name(signal_name)

    engine = signal("EMS_EngineData", "EngineSpeed")
    assert engine.unit == "rpm" and engine.scale < 1 and engine.minimum == 0
    assert engine.maximum >= 8000
    for name in ("DriverDemandTorque", "ActualTorque"):
        torque = signal("EMS_EngineData", name)
        assert torque.unit == "Nm" and torque.is_signed and torque.scale <= 0.1
        assert torque.minimum <= -200 and torque.maximum >= 600
    for message_name, wheels in (("ESC_WheelSpeedFront", ("FL", "FR")),
                                 ("ESC_WheelSpeedRear", ("RL", "RR"))):
        for wheel in wheels:
            speed = signal(message_name, f"WheelSpeed{wheel}")
            assert speed.unit == "rad/s" and speed.scale <= 0.005 and speed.maximum >= 300
    comp = signal("ASC_TorqueComp", "TorqueComp")
    assert comp.unit == "Nm" and comp.scale <= 0.05
    assert comp.minimum <= -300 and comp.maximum >= 300
    slope = signal("ASC_Status", "SlopeEstimate")
    assert slope.scale == 0.01 and slope.minimum == 0 and slope.maximum >= 80
    assert signal("ASC_Status", "FaultFlags").length == 16


def test_every_range_fits_in_its_raw_bits(database):
    for message in database.messages:
        for signal in message.signals:
            if signal.is_signed:
                raw_low, raw_high = -(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1
            else:
                raw_low, raw_high = 0, (1 << signal.length) - 1
            raw_min = (signal.minimum - signal.offset) / signal.scale
            raw_max = (signal.maximum - signal.offset) / signal.scale
            assert raw_low <= raw_min <= raw_max <= raw_high, f"{message.name}.{signal.name}"
            for raw_choice in (signal.choices or {}):
                assert raw_min <= raw_choice <= raw_max, f"{message.name}.{signal.name}"


@pytest.mark.parametrize(("message_name", "signal_name", "enum_class"), [
    ("ASC_TorqueComp", "Mode", AscMode),
    ("ASC_Status", "RoadClass", RoadClass),
])
def test_python_enums_mirror_the_value_tables(database, message_name, signal_name, enum_class):
    signal = database.get_message_by_name(message_name).get_signal_by_name(signal_name)
    assert {raw: str(name) for raw, name in signal.choices.items()} == {
        member.value: member.name for member in enum_class}
    assert signal.maximum == max(enum_class)


def test_fault_flags_mirror_the_dbc_comment(database):
    comment = database.get_message_by_name("ASC_Status").get_signal_by_name("FaultFlags").comment
    documented = {int(bit): name for bit, name in re.findall(r"^bit (\d+) (\w+):", comment, re.M)}
    assert documented == {member.value.bit_length() - 1: member.name for member in FaultFlag}
    for message_name, flag in TIMEOUT_FAULT_BY_MESSAGE.items():
        assert database.get_message_by_name(message_name)
        assert message_name in comment.splitlines()[flag.value.bit_length()]


def test_markdown_table_has_a_row_per_signal(database):
    table = dbc.markdown_table(database)
    lines = table.strip().splitlines()
    assert lines[0].startswith("| id | message | sender | receivers | cycle [ms] | DLC |")
    n_signals = sum(len(message.signals) for message in database.messages)
    assert len(lines) == 2 + n_signals
    assert "| 0x111 | ESC_WheelSpeedFront | ESC | ASC | 20 | 8 | P01 0x0A03 | CRC |" in table
    assert all(line.count("|") == lines[0].count("|") for line in lines)


def test_node_message_lookups(database):
    assert [m.name for m in dbc.messages_received_by(database, "ASC")] == [
        "EMS_EngineData", "ESC_WheelSpeedRear", "ESC_WheelSpeedFront"]
    assert [m.name for m in dbc.messages_sent_by(database, "ASC")] == [
        "ASC_TorqueComp", "ASC_Status"]
    assert [m.name for m in dbc.messages_received_by(database, "EMS")] == [
        "ASC_TorqueComp", "ASC_Status"]


def _variant(tmp_path, old, new):
    text = dbc.find_dbc_path().read_text()
    assert old in text
    path = tmp_path / "variant.dbc"
    path.write_text(text.replace(old, new, 1))
    return path


def test_load_database_is_strict(tmp_path):
    overlapping = _variant(tmp_path, "SG_ EngineSpeed : 16|16@1+", "SG_ EngineSpeed : 28|16@1+")
    with pytest.raises(cantools.database.UnsupportedDatabaseFormatError, match="overlap"):
        dbc.load_database(overlapping)


def test_the_codec_refuses_a_layout_the_e2e_library_cannot_protect(tmp_path):
    from antishuffle.bus.codec import MessageCodec

    moved = _variant(tmp_path, "SG_ AliveCounter : 8|4@1+ (1,0) [0|14]",
                     "SG_ AliveCounter : 12|4@1+ (1,0) [0|14]")
    with pytest.raises(ValueError, match="AliveCounter must be unsigned"):
        MessageCodec(dbc.load_database(moved))
    unprotected = _variant(tmp_path, 'BA_ "E2EProfile" BO_ 768 1;', "")
    with pytest.raises(ValueError, match="ASC_Status has no E2E profile"):
        MessageCodec(dbc.load_database(unprotected))


def test_a_message_without_the_fast_layout_is_coded_by_cantools(tmp_path, nominal_values):
    """A big-endian EngineSpeed: FrameLayout cannot take it, so cantools encodes and decodes
    it; the frame is E2E-protected, carries the value big-endian, and decodes to the values."""
    database = dbc.load_database(_variant(tmp_path, "SG_ EngineSpeed : 16|16@1+", "SG_ EngineSpeed : 23|16@0+"))
    message = database.get_message_by_name("EMS_EngineData")
    assert FrameLayout.of(message) is None
    codec = MessageCodec(database)
    values = dict(nominal_values["EMS_EngineData"])
    frame = codec.encode("EMS_EngineData", values)
    assert len(frame.data) == 8 and frame.data[2:4] == round(values["EngineSpeed"] / 0.25).to_bytes(2, "big")
    assert message.decode(frame.data)[COUNTER_SIGNAL] == 0
    result = codec.decode(frame.frame_id, frame.data)
    assert result.status is FrameStatus.OK and dict(result.signals) == pytest.approx(values)
    corrupted = bytes([frame.data[0] ^ 1]) + frame.data[1:]
    assert codec.decode(frame.frame_id, corrupted).status is FrameStatus.CRC_ERROR
    assert frame.data[1] >> 4 == 0                                  # unused bits are 0, as on the fast path
    limits = codec.signal_range("EMS_EngineData", "EngineSpeed")    # the slack holds on this path too
    edge = codec.encode("EMS_EngineData", {**values, "EngineSpeed": limits.maximum + limits.tolerance})
    assert codec.decode(edge.frame_id, edge.data).signals["EngineSpeed"] == limits.maximum


def test_any_failure_of_cantools_while_decoding_is_a_bad_frame(tmp_path, nominal_values, monkeypatch):
    database = dbc.load_database(_variant(tmp_path, "SG_ EngineSpeed : 16|16@1+", "SG_ EngineSpeed : 23|16@0+"))
    codec = MessageCodec(database)
    frame = codec.encode("EMS_EngineData", dict(nominal_values["EMS_EngineData"]))

    def fail(*args, **kwargs):
        raise cantools.database.DecodeError("no such multiplexer value")

    monkeypatch.setattr(database.get_message_by_name("EMS_EngineData"), "decode", fail)
    result = codec.decode(frame.frame_id, frame.data)
    assert (result.status, result.message_name, result.detail) == (
        FrameStatus.DECODE_ERROR, "EMS_EngineData", "DecodeError: no such multiplexer value")


def test_an_extended_id_message_is_encoded_and_sent_as_one(tmp_path, nominal_values):
    text = dbc.find_dbc_path().read_text().replace("BO_ 256 ", "BO_ 2147483904 ")    # 0x100 with the extended bit
    path = tmp_path / "extended.dbc"
    path.write_text(text)
    codec = MessageCodec(dbc.load_database(path))
    frame = codec.encode("EMS_EngineData", dict(nominal_values["EMS_EngineData"]))
    assert (frame.message_name, frame.frame_id, frame.is_extended_id) == ("EMS_EngineData", 0x100, True)
    assert frame.to_can_message().is_extended_id is True
    assert codec.decode(0x100, frame.data, is_extended_id=True).ok
    assert codec.decode(0x100, frame.data).status is FrameStatus.UNKNOWN_ID    # the 11-bit id is another frame
    monitor = ReceiveMonitor(dbc.load_database(path), ["EMS_EngineData"])
    assert monitor.update(0x100, frame.data, 0, is_extended_id=True).ok
    assert monitor.update(0x100, frame.data, 0).status is FrameStatus.UNKNOWN_ID


def test_a_message_with_value_tables_off_the_fast_path_decodes_to_numbers(tmp_path, nominal_values):
    """ASC_TorqueComp's Mode and Active have value tables (VAL_): through cantools the codec
    still hands numbers on, not choice names."""
    database = dbc.load_database(_variant(tmp_path, "SG_ TorqueComp : 16|16@1-", "SG_ TorqueComp : 23|16@0-"))
    assert FrameLayout.of(database.get_message_by_name("ASC_TorqueComp")) is None
    codec = MessageCodec(database)
    values = dict(nominal_values["ASC_TorqueComp"])
    frame = codec.encode("ASC_TorqueComp", values)
    result = codec.decode(frame.frame_id, frame.data)
    assert result.ok and dict(result.signals) == pytest.approx(values)
    assert all(type(v) in (int, float) for v in result.signals.values())


@pytest.mark.parametrize("kwargs, error", [
    ({"profile": "P03", "length_bytes": 8}, "unknown E2E profile 'P03'; known: ['P01', 'P02']"),
    ({"profile": "P01", "length_bytes": 1}, "E2E length must be 2..8 bytes, got 1"),
    ({"profile": "P01", "length_bytes": 9}, "E2E length must be 2..8 bytes, got 9"),
    ({"profile": "P01", "length_bytes": 8, "data_id": 0x10000}, "E2E data ID must be 0..0xFFFF, got 65536"),
    ({"profile": "P01", "length_bytes": 8, "data_id": -1}, "E2E data ID must be 0..0xFFFF, got -1"),
    ({"profile": "P02", "length_bytes": 8, "data_id_list": bytes(15)}, "profile 2 needs a 16-byte data ID list, got 15 bytes"),
])
def test_an_e2e_configuration_out_of_its_ranges_is_refused(kwargs, error):
    with pytest.raises(ValueError) as caught:
        E2EConfig(**kwargs)
    assert str(caught.value) == error


@pytest.mark.parametrize("kwargs", [{"profile": "P01", "length_bytes": 2}, {"profile": "P01", "length_bytes": 8},
                                    {"profile": "P01", "length_bytes": 8, "data_id": 0xFFFF},
                                    {"profile": "P02", "length_bytes": 8, "data_id_list": bytes(range(16))}])
def test_an_e2e_configuration_at_its_bounds_is_taken(kwargs):
    assert E2EConfig(**kwargs).profile == kwargs["profile"]


def test_a_message_without_a_crc_signal_is_named(database):
    message = database.get_message_by_name("XCP_Command")
    with pytest.raises(ValueError) as caught:
        check_layout(message)
    assert str(caught.value) == "XCP_Command has no CRC signal"


def test_the_e2e_table_reads_profile_2_and_skips_unprotected_messages_anywhere(tmp_path):
    """EMS_EngineData unprotected (first in the DBC) and ESC_WheelSpeedRear on profile 2: the
    table skips the one, reads the other's data ID list, and still has the rest."""
    text = dbc.find_dbc_path().read_text()
    text = text.replace('BA_ "E2EProfile" BO_ 256 1;', 'BA_ "E2EProfile" BO_ 256 0;')
    ids = bytes(range(0x20, 0x30))
    text = text.replace('BA_ "E2EProfile" BO_ 272 1;',
                        f'BA_ "E2EProfile" BO_ 272 2;\nBA_ "E2EDataIDList" BO_ 272 "{ids.hex()}";')
    path = tmp_path / "p02.dbc"
    path.write_text(text)
    table = e2e_table(dbc.load_database(path))
    assert "EMS_EngineData" not in table and {"ESC_WheelSpeedFront", "ASC_TorqueComp", "ASC_Status"} <= set(table)
    rear = table["ESC_WheelSpeedRear"]
    assert (rear.profile, rear.data_id_list, rear.counter_modulus) == ("P02", ids, 16)
