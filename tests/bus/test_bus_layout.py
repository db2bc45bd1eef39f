"""FrameLayout (the codec's fast pack/unpack) gives cantools' bits and values exactly."""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given, settings, strategies as st

from antishuffle.bus.layout import FrameLayout

MESSAGE_NAMES = ("EMS_EngineData", "ESC_WheelSpeedRear", "ESC_WheelSpeedFront",
                 "ASC_TorqueComp", "ASC_Status")


@pytest.mark.parametrize("message_name", MESSAGE_NAMES)
def test_every_shipped_message_has_a_layout(database, message_name):
    assert FrameLayout.of(database.get_message_by_name(message_name)) is not None


@pytest.mark.parametrize("message_name", MESSAGE_NAMES)
@settings(max_examples=300, deadline=None)
@given(data=st.binary(min_size=8, max_size=8))
def test_unpack_is_cantools_decode(database, message_name, data):
    message = database.get_message_by_name(message_name)
    expected = message.decode(data, decode_choices=False, scaling=True)
    got = FrameLayout.of(message).unpack(data)
    assert got == expected
    assert {k: type(v) for k, v in got.items()} == {k: type(v) for k, v in expected.items()}


@pytest.mark.parametrize("message_name", MESSAGE_NAMES)
@settings(max_examples=300, deadline=None)
@given(fractions=st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8))
def test_pack_is_cantools_encode(database, message_name, fractions):
    message = database.get_message_by_name(message_name)
    values = {s.name: s.minimum + f * (s.maximum - s.minimum) for s, f in zip(message.signals, fractions)}
    expected = message.encode(values, scaling=True, padding=False, strict=False)
    assert bytes(FrameLayout.of(message).pack(values)) == expected


def test_a_raw_value_too_wide_for_its_bits_raises(database):
    layout = FrameLayout.of(database.get_message_by_name("ASC_TorqueComp"))
    values = {"CRC": 0, "AliveCounter": 0, "Mode": 1, "Active": 1, "TorqueComp": 5000.0}  # raw 100000 > 16 bits
    with pytest.raises(ValueError, match="does not fit"):
        layout.pack(values)


def test_big_endian_float_and_multiplexed_messages_fall_back_to_cantools():
    db = cantools.database.load_string('''VERSION ""
BS_:
BU_: A
BO_ 1 BigEndian: 8 A
 SG_ S : 7|16@0+ (1,0) [0|65535] "" A
BO_ 2 Float: 8 A
 SG_ F : 0|32@1- (1,0) [0|1] "" A
BO_ 3 Mux: 8 A
 SG_ M M : 0|8@1+ (1,0) [0|255] "" A
 SG_ X m1 : 8|8@1+ (1,0) [0|255] "" A
SIG_VALTYPE_ 2 F : 1;
''', database_format="dbc")
    for name in ("BigEndian", "Float", "Mux"):
        assert FrameLayout.of(db.get_message_by_name(name)) is None, name
