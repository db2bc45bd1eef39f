"""MessageCodec: round trips at the range limits, counters, E2E, strict encode errors,
and each decode rejection with its status."""

from __future__ import annotations

import math

import cantools
import pytest

from antishuffle.bus import e2e
from antishuffle.bus.codec import (
    CodecError,
    FrameStatus,
    MessageCodec,
    SignalRange,
    SignalRangeError,
    SignalSetError,
    UnknownMessageError,
    _signal_range,
    classify_counter,
)

MESSAGE_NAMES = ("EMS_EngineData", "ESC_WheelSpeedRear", "ESC_WheelSpeedFront",
                 "ASC_TorqueComp", "ASC_Status")


def _limit_values(codec, message_name, point):
    """Every payload signal at its minimum, its maximum, or zero (clipped into range)."""
    values = {}
    for name in codec.payload_signal_names(message_name):
        limits = codec.signal_range(message_name, name)
        values[name] = {"min": limits.minimum, "max": limits.maximum,
                        "zero": min(max(0.0, limits.minimum), limits.maximum)}[point]
    return values


@pytest.mark.parametrize("point", ["min", "max", "zero"])
@pytest.mark.parametrize("message_name", MESSAGE_NAMES)
def test_round_trip_at_range_limits(database, codec, message_name, point):
    values = _limit_values(codec, message_name, point)
    frame = codec.encode(message_name, values)
    message = database.get_message_by_name(message_name)
    assert frame.frame_id == message.frame_id and len(frame.data) == message.length
    result = codec.decode(frame.frame_id, frame.data, dlc=len(frame.data))
    assert result.status is FrameStatus.OK, result.detail
    assert result.message_name == message_name and result.counter == 0
    assert set(result.signals) == set(values)
    for name, value in values.items():
        scale = message.get_signal_by_name(name).scale
        assert result.signals[name] == pytest.approx(value, abs=scale / 2)


def test_values_are_quantized_to_the_nearest_step(codec):
    frame = codec.encode("ESC_WheelSpeedFront", {"WheelSpeedFL": 16.7012, "WheelSpeedFR": 0.0024})
    signals = codec.decode(frame.frame_id, frame.data).signals
    assert signals["WheelSpeedFL"] == pytest.approx(16.700)
    assert signals["WheelSpeedFR"] == pytest.approx(0.0)


def test_counter_advances_per_message_and_wraps_14_to_0(codec, nominal_values):
    counters = [codec.encode("EMS_EngineData", nominal_values["EMS_EngineData"]).counter
                for _ in range(32)]
    assert counters == [k % 15 for k in range(32)]
    other = codec.encode("ESC_WheelSpeedFront", nominal_values["ESC_WheelSpeedFront"])
    assert other.counter == 0  # each message has its own counter


def test_consecutive_encoded_frames_decode_in_sequence(codec, nominal_values):
    previous = None
    for _ in range(40):
        frame = codec.encode("ASC_TorqueComp", nominal_values["ASC_TorqueComp"])
        result = codec.decode(frame.frame_id, frame.data, previous_counter=previous)
        assert result.ok, result.detail
        previous = result.counter


def test_every_single_bit_flip_is_a_crc_error(codec, nominal_values):
    frame = codec.encode("ESC_WheelSpeedRear", nominal_values["ESC_WheelSpeedRear"])
    for bit in range(8 * len(frame.data)):
        corrupted = bytearray(frame.data)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        result = codec.decode(frame.frame_id, bytes(corrupted))
        assert result.status is FrameStatus.CRC_ERROR, bit
        assert result.signals is None and result.counter is None


def test_a_frame_under_another_id_fails_its_crc(codec, nominal_values):
    """The data ID protects against masquerading: same layout, other message."""
    rear = codec.encode("ESC_WheelSpeedRear", {"WheelSpeedRL": 16.9, "WheelSpeedRR": 17.005})
    front_id = codec.frame_id("ESC_WheelSpeedFront")
    assert codec.decode(front_id, rear.data).status is FrameStatus.CRC_ERROR


def test_encoded_frame_to_can_message(codec, nominal_values):
    frame = codec.encode("ASC_Status", nominal_values["ASC_Status"])
    message = frame.to_can_message()
    assert message.arbitration_id == 0x300 and bytes(message.data) == frame.data
    assert message.dlc == 8 and message.is_extended_id is False and message.is_fd is False
    assert frame.message_name == "ASC_Status" and frame.is_extended_id is False


# ------------------------------------------------------------------ encode errors


@pytest.mark.parametrize(("value", "bound_name", "bound"), [
    (-0.01, "minimum", 0.0),
    (10000.25, "maximum", 10000.0),
    (math.nan, "finite", None),
    (math.inf, "finite", None),
    ("2000", "finite", None),
])
def test_out_of_range_encode_raises_a_typed_error(codec, nominal_values, value, bound_name, bound):
    values = {**nominal_values["EMS_EngineData"], "EngineSpeed": value}
    with pytest.raises(SignalRangeError) as caught:
        codec.encode("EMS_EngineData", values)
    error = caught.value
    assert isinstance(error, CodecError) and isinstance(error, ValueError)
    assert (error.message_name, error.signal_name, error.bound_name, error.bound) == (
        "EMS_EngineData", "EngineSpeed", bound_name, bound)
    assert error.value is value or (isinstance(value, float) and math.isnan(value))
    assert "EMS_EngineData.EngineSpeed" in str(error)


def test_a_failed_encode_does_not_use_up_a_counter(codec, nominal_values):
    with pytest.raises(SignalRangeError):
        codec.encode("ASC_TorqueComp", {**nominal_values["ASC_TorqueComp"], "TorqueComp": 401})
    assert codec.encode("ASC_TorqueComp", nominal_values["ASC_TorqueComp"]).counter == 0


def test_float_rounding_at_a_bound_is_accepted(codec, nominal_values):
    values = {**nominal_values["ASC_Status"], "SlopeEstimate": 0.1 * 3 * 800 / 3}  # 80.000...01
    assert codec.encode("ASC_Status", values)


@pytest.mark.parametrize("change", ["missing", "extra", "crc", "counter"])
def test_encode_needs_exactly_the_payload_signals(codec, nominal_values, change):
    values = dict(nominal_values["ASC_TorqueComp"])
    if change == "missing":
        del values["Active"]
    elif change == "extra":
        values["Bogus"] = 1
    elif change == "crc":
        values["CRC"] = 0
    else:
        values["AliveCounter"] = 3
    with pytest.raises(SignalSetError) as caught:
        codec.encode("ASC_TorqueComp", values)
    assert str(caught.value) == {
        "missing": "ASC_TorqueComp: missing signals ['Active'], unexpected signals []",
        "extra": "ASC_TorqueComp: missing signals [], unexpected signals ['Bogus']",
        "crc": "ASC_TorqueComp: missing signals [], unexpected signals ['CRC'] "
               "(CRC and AliveCounter are filled by the codec)",
        "counter": "ASC_TorqueComp: missing signals [], unexpected signals ['AliveCounter'] "
                   "(CRC and AliveCounter are filled by the codec)",
    }[change]


def test_unknown_message_name_raises(codec):
    with pytest.raises(UnknownMessageError, match="NoSuchMessage") as caught:
        codec.encode("NoSuchMessage", {})
    assert isinstance(caught.value, KeyError)


def test_saturate_clips_to_the_dbc_range_and_leaves_the_rest(codec):
    saturated = codec.saturate("ESC_WheelSpeedFront",
                               {"WheelSpeedFL": -0.03, "WheelSpeedFR": 400.0})
    assert saturated == {"WheelSpeedFL": 0.0, "WheelSpeedFR": 320.0}
    kept = codec.saturate("ESC_WheelSpeedFront", {"WheelSpeedFL": math.nan, "Bogus": 1})
    assert math.isnan(kept["WheelSpeedFL"]) and kept["Bogus"] == 1


# ------------------------------------------------------------------ decode rejections


def test_unknown_id(codec):
    assert codec.decode(0x7FF, bytes(8)).status is FrameStatus.UNKNOWN_ID
    # a known id as a 29-bit id is another frame
    result = codec.decode(0x100, bytes(8), is_extended_id=True)
    assert result.status is FrameStatus.UNKNOWN_ID and result.message_name is None


@pytest.mark.parametrize(("length", "dlc"), [(7, None), (0, None), (9, None), (8, 7), (7, 8)])
def test_wrong_dlc(codec, nominal_values, length, dlc):
    frame = codec.encode("EMS_EngineData", nominal_values["EMS_EngineData"])
    data = (frame.data + b"\x00")[:length]
    result = codec.decode(frame.frame_id, data, dlc=dlc)
    assert result.status is FrameStatus.WRONG_DLC and result.signals is None


def test_out_of_range_raw_value(codec, raw_frame):
    data = raw_frame("EMS_EngineData", {"EngineSpeed": 0xFFFF}, counter=0)  # 16383.75 rpm
    result = codec.decode(0x100, data)
    assert result.status is FrameStatus.OUT_OF_RANGE and "EngineSpeed" in result.detail
    assert result.signals is None


def test_enumeration_raw_value_beyond_the_table_is_out_of_range(codec, raw_frame):
    data = raw_frame("ASC_TorqueComp", {"Mode": 7}, counter=0)
    assert codec.decode(0x120, data).status is FrameStatus.OUT_OF_RANGE


def test_profile1_counter_15_is_rejected_by_the_e2e_check(codec, raw_frame):
    """autosar-e2e's profile 1 check refuses counter 15 whatever the CRC byte; were it
    ever to pass, the DBC range 0..14 of AliveCounter would still reject it."""
    data = bytearray(raw_frame("ESC_WheelSpeedFront", {}, counter=15))
    statuses = set()
    for crc in range(256):
        data[0] = crc
        statuses.add(codec.decode(0x111, bytes(data)).status)
    assert statuses == {FrameStatus.CRC_ERROR}


def test_repeated_and_skipped_counters(codec, raw_frame):
    frame_at = {counter: raw_frame("ESC_WheelSpeedFront", {}, counter=counter)
                for counter in range(15)}
    repeated = codec.decode(0x111, frame_at[5], previous_counter=5)
    assert repeated.status is FrameStatus.COUNTER_REPEATED and repeated.counter == 5
    assert repeated.signals is None
    skipped = codec.decode(0x111, frame_at[8], previous_counter=5)
    assert skipped.status is FrameStatus.COUNTER_SKIPPED and skipped.counter == 8
    assert codec.decode(0x111, frame_at[7], previous_counter=5).ok  # one frame lost
    assert codec.decode(0x111, frame_at[0], previous_counter=14).ok  # wrap


@pytest.mark.parametrize(("previous", "received", "expected"), [
    (None, 9, FrameStatus.OK),
    (3, 4, FrameStatus.OK),
    (3, 5, FrameStatus.OK),
    (3, 6, FrameStatus.COUNTER_SKIPPED),
    (3, 3, FrameStatus.COUNTER_REPEATED),
    (14, 0, FrameStatus.OK),
    (13, 0, FrameStatus.OK),
    (12, 0, FrameStatus.COUNTER_SKIPPED),
    (4, 3, FrameStatus.COUNTER_SKIPPED),  # a step back is a (long) skip
])
def test_classify_counter(previous, received, expected):
    assert classify_counter(previous=previous, received=received, modulus=15,
                            max_delta=2) is expected


def test_max_counter_delta_is_configurable_and_checked(database, raw_frame):
    strict = MessageCodec(database, max_counter_delta=1)
    frame = raw_frame("ESC_WheelSpeedFront", {}, counter=7)
    assert strict.decode(0x111, frame, previous_counter=5).status is FrameStatus.COUNTER_SKIPPED
    for bad in (0, 15):
        with pytest.raises(ValueError) as caught:
            MessageCodec(database, max_counter_delta=bad)
        assert str(caught.value) == f"max_counter_delta must be 1..14, got {bad}"   # profile 1 counts 0..14


def test_decode_does_not_modify_its_input(codec, nominal_values):
    frame = codec.encode("ASC_Status", nominal_values["ASC_Status"])
    buffer = bytearray(frame.data)
    codec.decode(frame.frame_id, buffer)
    assert bytes(buffer) == frame.data


# ------------------------------------------------------------------ E2E profiles


def test_profile2_through_the_same_table():
    config = e2e.E2EConfig(profile="P02", length_bytes=8, data_id_list=bytes(range(16, 32)))
    assert config.counter_modulus == 16
    frame = bytearray(8)
    frame[1] = 15
    frame[5] = 0xA5
    e2e.protect(frame, config)
    assert e2e.check(frame, config)
    frame[5] ^= 1
    assert not e2e.check(frame, config)


def test_e2e_check_never_raises_on_short_frames(database):
    config = e2e.e2e_table(database)["EMS_EngineData"]
    for length in range(0, 10):
        assert e2e.check(bytes(length), config) is False or length == 8


@pytest.mark.parametrize("kwargs", [
    {"profile": "P99", "length_bytes": 8},
    {"profile": "P01", "length_bytes": 1},
    {"profile": "P01", "length_bytes": 8, "data_id": 0x10000},
    {"profile": "P02", "length_bytes": 8, "data_id_list": b"\x00" * 15},
])
def test_invalid_e2e_configs_are_refused(kwargs):
    with pytest.raises(ValueError):
        e2e.E2EConfig(**kwargs)


@pytest.mark.parametrize(("value", "text"), [
    (-0.01, "EMS_EngineData.EngineSpeed must be >= minimum 0, got -0.01"),
    (10000.25, "EMS_EngineData.EngineSpeed must be <= maximum 10000, got 10000.25"),
    (math.nan, "EMS_EngineData.EngineSpeed must be a finite number, got nan"),
    ("2000", "EMS_EngineData.EngineSpeed must be a finite number, got '2000'"),
])
def test_an_encode_error_says_which_bound_and_the_value(codec, nominal_values, value, text):
    with pytest.raises(SignalRangeError) as caught:
        codec.encode("EMS_EngineData", {**nominal_values["EMS_EngineData"], "EngineSpeed": value})
    assert str(caught.value) == text


def test_values_at_the_edge_of_the_rounding_slack_are_encoded(codec, nominal_values):
    """The slack is 1e-6 of a scale step on both sides, its edges included (TorqueComp: scale
    0.05 Nm, range -400..400)."""
    limits = codec.signal_range("ASC_TorqueComp", "TorqueComp")
    assert limits.tolerance == pytest.approx(0.05e-6)
    for torque in (limits.minimum - limits.tolerance, limits.maximum + limits.tolerance):
        frame = codec.encode("ASC_TorqueComp", {**nominal_values["ASC_TorqueComp"], "TorqueComp": torque})
        assert codec.decode(frame.frame_id, frame.data).signals["TorqueComp"] == pytest.approx(torque, abs=1e-6)
    with pytest.raises(SignalRangeError):
        codec.encode("ASC_TorqueComp", {**nominal_values["ASC_TorqueComp"], "TorqueComp": 400.0 + 1e-6})


def test_signal_range_of_an_unknown_signal_names_it(codec):
    with pytest.raises(SignalSetError, match="ASC_TorqueComp has no signal 'Torque'"):
        codec.signal_range("ASC_TorqueComp", "Torque")


def test_message_name_by_id(codec):
    assert codec.message_name(0x120) == "ASC_TorqueComp"
    assert codec.message_name(0x120, is_extended_id=True) is None     # the DBC has 11-bit ids only
    assert codec.message_name(0x7FF) is None


def test_a_decode_result_names_the_frame_and_what_failed(codec, nominal_values):
    frame = codec.encode("ESC_WheelSpeedFront", nominal_values["ESC_WheelSpeedFront"])
    ok = codec.decode(frame.frame_id, frame.data)
    assert (ok.frame_id, ok.message_name, ok.counter) == (0x111, "ESC_WheelSpeedFront", 0)
    unknown = codec.decode(0x7FF, frame.data)
    assert (unknown.status, unknown.frame_id, unknown.detail) == (FrameStatus.UNKNOWN_ID, 0x7FF, "id not in the DBC")
    short = codec.decode(frame.frame_id, frame.data[:7])
    assert (short.status, short.frame_id, short.detail) == (
        FrameStatus.WRONG_DLC, 0x111, "7 data bytes, DLC None, DBC length 8")
    bad = codec.decode(frame.frame_id, bytes([frame.data[0] ^ 1]) + frame.data[1:])
    assert (bad.status, bad.detail) == (FrameStatus.CRC_ERROR, "P01 CRC mismatch")
    repeated = codec.decode(frame.frame_id, frame.data, previous_counter=0)
    assert (repeated.status, repeated.detail, repeated.counter) == (FrameStatus.COUNTER_REPEATED, "counter 0 after 0", 0)


def test_a_signal_range_holds_its_slack_inclusive():
    limits = SignalRange(minimum=0.0, maximum=10.0, tolerance=0.25)
    assert limits.contains(-0.25) and limits.contains(10.25) and limits.contains(5.0)
    assert not limits.contains(-0.2500001) and not limits.contains(10.2500001)


@pytest.mark.parametrize("minimum, maximum", [(None, 10.0), (0.0, None)])
def test_a_signal_without_a_dbc_range_is_refused(minimum, maximum):
    signal = cantools.database.can.Signal("Speed", start=16, length=16, minimum=minimum, maximum=maximum)
    message = cantools.database.can.Message(0x123, "Probe", 8, [signal])
    with pytest.raises(ValueError, match="Probe.Speed has no minimum/maximum in the DBC"):
        _signal_range(message, "Speed")
