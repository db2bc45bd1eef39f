"""Golden byte vectors: the first two frames (counters 0 and 1) of each message for the
nominal values, computed once and written here. A change in layout, scaling, rounding,
byte order, data ID or CRC shows up as a failure of this test."""

from __future__ import annotations

import pytest

GOLDEN = {
    # message name: (frame id, bytes of counter 0, bytes of counter 1)
    "EMS_EngineData": (0x100, "52003922840383ff", "0f013922840383ff"),
    "ESC_WheelSpeedRear": (0x110, "b100050d060d0000", "ec01050d060d0000"),
    "ESC_WheelSpeedFront": (0x111, "5200340d490d0000", "0f01340d490d0000"),
    "ASC_TorqueComp": (0x120, "0d9017fd00000000", "509117fd00000000"),
    "ASC_Status": (0x300, "2b20a70610020300", "7621a70610020300"),
}


@pytest.mark.parametrize("message_name", sorted(GOLDEN))
def test_encoding_matches_the_golden_bytes(codec, nominal_values, message_name):
    frame_id, first, second = GOLDEN[message_name]
    frames = [codec.encode(message_name, nominal_values[message_name]) for _ in range(2)]
    assert [frame.frame_id for frame in frames] == [frame_id, frame_id]
    assert [frame.data.hex() for frame in frames] == [first, second]


@pytest.mark.parametrize("message_name", sorted(GOLDEN))
def test_golden_bytes_decode_to_the_nominal_values(codec, nominal_values, message_name):
    frame_id, first, second = GOLDEN[message_name]
    result = codec.decode(frame_id, bytes.fromhex(first))
    assert result.ok and result.counter == 0
    assert dict(result.signals) == pytest.approx(dict(nominal_values[message_name]))
    assert codec.decode(frame_id, bytes.fromhex(second), previous_counter=0).ok
