"""ReceiveMonitor: validity from synthetic timestamps, no partial update on a bad frame,
counter sequence and re-synchronization, error counters and fault flags."""

from __future__ import annotations

import pytest

from antishuffle.bus.codec import FrameStatus
from antishuffle.bus.enums import FaultFlag
from antishuffle.bus.monitor import ReceiveMonitor

MS = 1_000_000  # ns
FRONT = "ESC_WheelSpeedFront"
FRONT_ID = 0x111
ASC_INPUTS = ("EMS_EngineData", "ESC_WheelSpeedRear", "ESC_WheelSpeedFront")


@pytest.fixture
def monitor(database):
    return ReceiveMonitor(database, ASC_INPUTS)


@pytest.fixture
def front_frame(physical_frame):
    """``front_frame(counter, fl=16.9)``: a correct ESC_WheelSpeedFront frame."""
    def build(counter, fl=16.9):
        return physical_frame(FRONT, {"WheelSpeedFL": fl, "WheelSpeedFR": 17.0},
                              counter=counter)
    return build


def test_construction_checks_names_and_derives_timeouts(database):
    with pytest.raises(ValueError, match="NoSuchMessage"):
        ReceiveMonitor(database, ["EMS_EngineData", "NoSuchMessage"])
    with pytest.raises(ValueError, match="not monitored"):
        ReceiveMonitor(database, ["EMS_EngineData"], timeouts_ns={"ASC_Status": 1})
    with pytest.raises(ValueError):
        ReceiveMonitor(database, [])
    monitor = ReceiveMonitor(database, ["ASC_TorqueComp", "ASC_Status"],
                             timeouts_ns={"ASC_Status": 250 * MS})
    assert monitor.status("ASC_TorqueComp").timeout_ns == 60 * MS  # 3 x 20 ms
    assert monitor.status("ASC_Status").timeout_ns == 250 * MS
    assert ReceiveMonitor(database, ["ASC_Status"]).status("ASC_Status").timeout_ns == 300 * MS
    assert ReceiveMonitor(database, [FRONT], timeout_cycles=5).status(FRONT).timeout_ns == 100 * MS


def test_nothing_is_valid_before_the_first_frame(monitor):
    assert not monitor.all_valid and not monitor.can_valid
    assert monitor.values(FRONT) is None
    status = monitor.status(FRONT)
    assert status.last_status is None and status.last_valid_ns is None
    assert set(monitor.check_timeouts(10 * MS)) == set(ASC_INPUTS)


def test_a_message_times_out_and_comes_back_on_the_next_good_frame(monitor, front_frame):
    assert monitor.update(FRONT_ID, front_frame(0), 1_000 * MS).ok
    assert monitor.values(FRONT)["WheelSpeedFL"] == pytest.approx(16.9)
    assert FRONT not in monitor.check_timeouts(1_060 * MS)  # exactly the timeout: still valid
    assert monitor.is_valid(FRONT)
    assert FRONT in monitor.check_timeouts(1_060 * MS + 1)
    assert monitor.values(FRONT) is None and monitor.status(FRONT).values is None
    assert monitor.status(FRONT).timeout_count == 1
    # after the timeout the first frame re-synchronizes: counter 9 after 0 is accepted
    assert monitor.update(FRONT_ID, front_frame(9, fl=20.0), 1_200 * MS).ok
    assert monitor.values(FRONT)["WheelSpeedFL"] == pytest.approx(20.0)
    assert monitor.status(FRONT).timeout_count == 1


def test_update_applies_the_timeout_itself(monitor, front_frame):
    """A late bad frame does not find a stale message still valid."""
    monitor.update(FRONT_ID, front_frame(0), 0)
    result = monitor.update(FRONT_ID, front_frame(0), 100 * MS)  # also re-synchronized...
    assert result.ok  # ...so the old counter is accepted as a first frame
    monitor.update(FRONT_ID, bytes(8), 200 * MS)  # bad CRC, after the timeout
    assert not monitor.is_valid(FRONT)


@pytest.mark.parametrize(("name", "make_bad", "status"), [
    ("crc", lambda frame, raw: bytes([frame[0] ^ 0x01]) + frame[1:], FrameStatus.CRC_ERROR),
    ("repeated", lambda frame, raw: frame, FrameStatus.COUNTER_REPEATED),
    ("skipped", lambda frame, raw: raw(FRONT, {"WheelSpeedFL": 1}, counter=6),
     FrameStatus.COUNTER_SKIPPED),
    ("dlc", lambda frame, raw: frame[:6], FrameStatus.WRONG_DLC),
    ("range", lambda frame, raw: raw(FRONT, {"WheelSpeedFL": 0xFFFF}, counter=4),
     FrameStatus.OUT_OF_RANGE),
])
def test_a_bad_frame_is_rejected_and_updates_nothing(monitor, front_frame, raw_frame,
                                                     name, make_bad, status):
    good = front_frame(3)
    assert monitor.update(FRONT_ID, good, 0).ok
    before = monitor.status(FRONT)
    result = monitor.update(FRONT_ID, make_bad(good, raw_frame), 20 * MS)
    assert result.status is status and result.signals is None
    after = monitor.status(FRONT)
    assert after.values == before.values and after.values is before.values
    assert after.last_valid_ns == 0 and after.valid and after.ok_count == 1
    assert after.last_status is status
    assert after.error_counts == {status: 1}


def test_an_unknown_or_unmonitored_id_is_ignored(monitor, front_frame, codec, nominal_values):
    monitor.update(FRONT_ID, front_frame(0), 0)
    before = monitor.status(FRONT)
    assert monitor.update(0x7AB, bytes(8), MS).status is FrameStatus.UNKNOWN_ID
    own = codec.encode("ASC_TorqueComp", nominal_values["ASC_TorqueComp"])
    echoed = monitor.update(own.frame_id, own.data, 2 * MS)  # our own frame, echoed back
    assert echoed.status is FrameStatus.UNKNOWN_ID and echoed.message_name == "ASC_TorqueComp"
    assert monitor.ignored_frame_count == 2
    assert monitor.status(FRONT) == before


def test_rejected_frames_do_not_keep_a_message_valid(monitor, front_frame):
    monitor.update(FRONT_ID, front_frame(0), 0)
    for k in (1, 2, 3):
        monitor.update(FRONT_ID, front_frame(0), k * 20 * MS)  # repeated counter
    assert FRONT in monitor.check_timeouts(60 * MS + 1)
    assert monitor.status(FRONT).error_counts == {FrameStatus.COUNTER_REPEATED: 3}


def test_a_stuck_counter_stays_rejected_past_the_timeout(monitor, front_frame):
    monitor.update(FRONT_ID, front_frame(4), 0)
    statuses = [monitor.update(FRONT_ID, front_frame(4), k * 20 * MS).status
                for k in range(1, 20)]
    assert set(statuses) == {FrameStatus.COUNTER_REPEATED}
    assert not monitor.is_valid(FRONT)


def test_after_a_skip_the_next_frame_in_sequence_is_accepted(monitor, front_frame):
    monitor.update(FRONT_ID, front_frame(0), 0)
    assert monitor.update(FRONT_ID, front_frame(5), 20 * MS).status is FrameStatus.COUNTER_SKIPPED
    assert monitor.update(FRONT_ID, front_frame(6, fl=18.0), 40 * MS).ok
    assert monitor.values(FRONT)["WheelSpeedFL"] == pytest.approx(18.0)


def test_one_lost_frame_is_tolerated_and_the_counter_wraps(monitor, front_frame):
    counters = [13, 14, 0, 2, 3, 4, 6]  # 1 lost between 0 and 2, 1 lost between 4 and 6
    for k, counter in enumerate(counters):
        assert monitor.update(FRONT_ID, front_frame(counter), k * 20 * MS).ok, counter


def test_a_bad_crc_frame_does_not_move_the_counter_reference(monitor, front_frame):
    monitor.update(FRONT_ID, front_frame(0), 0)
    bad = bytearray(front_frame(1))
    bad[0] ^= 0xFF
    assert monitor.update(FRONT_ID, bytes(bad), 20 * MS).status is FrameStatus.CRC_ERROR
    assert monitor.update(FRONT_ID, front_frame(1), 40 * MS).ok


def test_all_valid_and_can_valid(monitor, physical_frame, nominal_values, front_frame):
    def send_all(counter, t_ns):
        for name in ASC_INPUTS:
            monitor.update({"EMS_EngineData": 0x100, "ESC_WheelSpeedRear": 0x110,
                            "ESC_WheelSpeedFront": FRONT_ID}[name],
                           physical_frame(name, nominal_values[name], counter=counter), t_ns)

    send_all(0, 0)
    assert monitor.all_valid and monitor.can_valid
    monitor.update(FRONT_ID, front_frame(0), 5 * MS)  # repeated: rejected
    assert monitor.all_valid and not monitor.can_valid
    send_all(1, 20 * MS)
    assert monitor.all_valid and monitor.can_valid
    monitor.check_timeouts(80 * MS + 1)
    assert not monitor.all_valid and not monitor.can_valid


def test_take_fault_flags(monitor, physical_frame, nominal_values, front_frame):
    for name, frame_id in (("EMS_EngineData", 0x100), ("ESC_WheelSpeedRear", 0x110)):
        monitor.update(frame_id, physical_frame(name, nominal_values[name], counter=0), 0)
    monitor.update(FRONT_ID, front_frame(0), 0)
    assert monitor.take_fault_flags() == FaultFlag(0)
    monitor.update(FRONT_ID, bytes(8), 10 * MS)
    monitor.update(FRONT_ID, front_frame(0)[:7], 11 * MS)
    assert monitor.take_fault_flags() == FaultFlag.CRC_ERROR | FaultFlag.DLC_ERROR
    assert monitor.take_fault_flags() == FaultFlag(0)  # cleared
    monitor.update(FRONT_ID, front_frame(1), 30 * MS)
    monitor.update(FRONT_ID, front_frame(2), 50 * MS)
    monitor.check_timeouts(61 * MS)  # EMS and rear time out, front is fresh
    expected = FaultFlag.EMS_ENGINE_DATA_TIMEOUT | FaultFlag.ESC_WHEEL_SPEED_REAR_TIMEOUT
    assert monitor.take_fault_flags() == expected
    assert monitor.take_fault_flags() == expected  # still invalid: still flagged


def test_timeout_bits_of_never_received_inputs(monitor):
    assert monitor.take_fault_flags() == (FaultFlag.EMS_ENGINE_DATA_TIMEOUT
                                          | FaultFlag.ESC_WHEEL_SPEED_FRONT_TIMEOUT
                                          | FaultFlag.ESC_WHEEL_SPEED_REAR_TIMEOUT)


def test_the_monitor_keeps_no_reference_to_caller_buffers(monitor, front_frame):
    buffer = bytearray(front_frame(0))
    monitor.update(FRONT_ID, buffer, 0)
    buffer[2:4] = b"\xff\xff"
    assert monitor.values(FRONT)["WheelSpeedFL"] == pytest.approx(16.9)
    with pytest.raises(TypeError):
        monitor.values(FRONT)["WheelSpeedFL"] = 0.0  # read-only view


def test_reading_an_unmonitored_message_raises(monitor):
    with pytest.raises(KeyError, match="not monitored"):
        monitor.values("ASC_Status")


def test_a_status_snapshot_names_its_message_and_shows_the_values_while_valid(monitor, front_frame):
    assert monitor.update(FRONT_ID, front_frame(0, fl=18.5), 0).ok
    status = monitor.status(FRONT)
    assert status.name == FRONT and status.valid
    assert status.values["WheelSpeedFL"] == pytest.approx(18.5) and status.values["WheelSpeedFR"] == pytest.approx(17.0)
    monitor.check_timeouts(61 * MS)
    assert monitor.status(FRONT).values is None                 # values only while valid


def test_messages_without_a_timeout_bit_set_none(database):
    """The plant's monitor watches the ECU's messages: ASC_Status has no FaultFlags bit of its
    own, and its timeout sets none (not some other message's)."""
    monitor = ReceiveMonitor(database, ["ASC_Status"])
    assert monitor.check_timeouts(0) == ("ASC_Status",)
    assert monitor.take_fault_flags() == FaultFlag(0)


def test_construction_errors_say_what_is_wrong(database):
    with pytest.raises(ValueError) as caught:
        ReceiveMonitor(database, [])
    assert str(caught.value) == "a ReceiveMonitor needs at least one message name"
    with pytest.raises(ValueError, match="timeout_cycles must be > 0, got 0"):
        ReceiveMonitor(database, [FRONT], timeout_cycles=0)
    assert ReceiveMonitor(database, [FRONT], timeout_cycles=0.5).status(FRONT).timeout_ns == 10 * MS
    with pytest.raises(ValueError, match="XCP_Command has no GenMsgCycleTime; give its timeout in timeouts_ns"):
        ReceiveMonitor(database, ["XCP_Command"])
    with pytest.raises(ValueError, match=f"timeout of {FRONT} must be > 0 ns, got 0"):
        ReceiveMonitor(database, [FRONT], timeouts_ns={FRONT: 0})
    assert ReceiveMonitor(database, [FRONT], timeouts_ns={FRONT: 1}).status(FRONT).timeout_ns == 1


def test_max_counter_delta_reaches_the_codec(database, front_frame):
    strict = ReceiveMonitor(database, [FRONT], max_counter_delta=1)
    assert strict.update(FRONT_ID, front_frame(0), 0).ok
    assert strict.update(FRONT_ID, front_frame(2), 20 * MS).status is FrameStatus.COUNTER_SKIPPED


def test_an_unmonitored_frame_is_reported_by_id_and_name(monitor):
    result = monitor.update(0x300, bytes(8), 0)
    assert (result.status, result.frame_id, result.message_name, result.detail) == (
        FrameStatus.UNKNOWN_ID, 0x300, "ASC_Status", "not monitored")
    assert monitor.update(0x300, bytes(8), 0, is_extended_id=True).message_name is None   # 29-bit 0x300: not in the DBC


def test_the_counter_reference_is_fresh_up_to_the_timeout(monitor, front_frame):
    """A repeated counter exactly one timeout after the reference is still a repeat; one ns
    later the reference is stale and the frame re-synchronizes."""
    assert monitor.update(FRONT_ID, front_frame(3), 0).ok
    assert monitor.update(FRONT_ID, front_frame(3), 60 * MS).status is FrameStatus.COUNTER_REPEATED
    assert monitor.update(FRONT_ID, front_frame(3), 120 * MS + 1).ok


def test_counts_and_the_valid_flag(monitor, front_frame):
    for k in range(3):
        assert monitor.update(FRONT_ID, front_frame(k), 20 * MS * k).ok
    assert monitor.status(FRONT).ok_count == 3
    monitor.check_timeouts(200 * MS)
    assert monitor.is_valid(FRONT) is False and monitor.status(FRONT).valid is False
    assert monitor.update(FRONT_ID, front_frame(9), 300 * MS).ok
    monitor.check_timeouts(400 * MS)
    assert monitor.status(FRONT).timeout_count == 2


def test_a_timeout_is_reported_even_when_the_message_is_back(monitor, front_frame):
    """FaultFlags: the fault was present at least once since the previous take, also when the
    message has come back since; with the other faults of that interval."""
    assert monitor.update(FRONT_ID, front_frame(0), 0).ok
    monitor.take_fault_flags()
    monitor.update(FRONT_ID, bytes(8), 10 * MS)                     # a CRC error first
    monitor.check_timeouts(61 * MS)                                 # then the timeout
    assert monitor.update(FRONT_ID, front_frame(5), 70 * MS).ok     # and back
    flags = monitor.take_fault_flags()
    assert flags & FaultFlag.ESC_WHEEL_SPEED_FRONT_TIMEOUT and flags & FaultFlag.CRC_ERROR


def test_a_timeout_of_a_message_without_a_bit_sets_none(database, physical_frame, nominal_values):
    plant = ReceiveMonitor(database, ["ASC_TorqueComp"])
    assert plant.update(0x120, physical_frame("ASC_TorqueComp", nominal_values["ASC_TorqueComp"], counter=0), 0).ok
    plant.check_timeouts(61 * MS)
    assert plant.update(0x120, physical_frame("ASC_TorqueComp", nominal_values["ASC_TorqueComp"], counter=4),
                        70 * MS).ok
    assert plant.take_fault_flags() == FaultFlag(0)
