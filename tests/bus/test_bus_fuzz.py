"""Property tests: whatever arrives on the bus, decoding and monitoring never raise and
never hand out an accepted value outside the DBC range."""

from __future__ import annotations

import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from antishuffle.bus import e2e
from antishuffle.bus.codec import FrameStatus, MessageCodec
from antishuffle.bus.dbc import load_database, signal_messages
from antishuffle.bus.monitor import ReceiveMonitor

DATABASE = load_database()  # read-only; hypothesis re-runs the test body many times
CODEC = MessageCodec(DATABASE)  # decode only: decoding keeps no state
E2E_TABLE = e2e.e2e_table(DATABASE)
KNOWN_IDS = [message.frame_id for message in DATABASE.messages]      # the XCP frames' ids too
SIGNAL_IDS = [message.frame_id for message in signal_messages(DATABASE)]
ALL_NAMES = [message.name for message in signal_messages(DATABASE)]
SETTINGS = settings(max_examples=2000, deadline=None)


@st.composite
def frames(draw):
    """(frame_id, is_extended_id, data, dlc): anything, biased towards known ids with
    a correct CRC so that the range checks are reached."""
    kind = draw(st.sampled_from(["any", "known_id", "known_id_valid_crc"]))
    if kind == "any":
        is_extended = draw(st.booleans())
        frame_id = draw(st.integers(0, 0x1FFFFFFF if is_extended else 0x7FF))
    else:
        is_extended = draw(st.booleans()) if kind == "known_id" else False
        frame_id = draw(st.sampled_from(KNOWN_IDS if kind == "known_id" else SIGNAL_IDS))
    data = bytearray(draw(st.binary(min_size=0, max_size=8)))
    if kind == "known_id_valid_crc":
        data = bytearray(draw(st.binary(min_size=8, max_size=8)))
        e2e.protect(data, E2E_TABLE[CODEC.message_name(frame_id)])
    dlc = draw(st.one_of(st.none(), st.just(len(data)), st.integers(0, 15)))
    return frame_id, is_extended, bytes(data), dlc


def _assert_in_range(message_name, values, in_dbc_range):
    message = DATABASE.get_message_by_name(message_name)
    for signal_name, value in values.items():
        assert in_dbc_range(message, signal_name, value), (message_name, signal_name, value)


@SETTINGS
@given(frame=frames(), previous_counter=st.one_of(st.none(), st.integers(0, 14)))
def test_decode_never_raises_and_accepts_only_in_range_values(frame, previous_counter,
                                                              in_dbc_range):
    frame_id, is_extended, data, dlc = frame
    result = CODEC.decode(frame_id, data, dlc=dlc, is_extended_id=is_extended,
                          previous_counter=previous_counter)
    assert isinstance(result.status, FrameStatus)
    event(result.status.value)  # shown by --hypothesis-show-statistics
    if result.ok:
        assert result.message_name is not None and len(data) == 8
        _assert_in_range(result.message_name, result.signals, in_dbc_range)
    else:
        assert result.signals is None


@settings(max_examples=300, deadline=None)
@given(sequence=st.lists(st.tuples(frames(), st.integers(0, 100_000_000)), max_size=40))
def test_monitor_never_raises_and_valid_values_stay_in_range(sequence, in_dbc_range):
    monitor = ReceiveMonitor(DATABASE, ALL_NAMES)
    now_ns = 0
    for (frame_id, is_extended, data, dlc), step_ns in sequence:
        now_ns += step_ns
        monitor.update(frame_id, data, now_ns, dlc=dlc, is_extended_id=is_extended)
        monitor.check_timeouts(now_ns)
        for name in ALL_NAMES:
            values = monitor.values(name)
            assert (values is not None) == monitor.is_valid(name)
            if values is not None:
                _assert_in_range(name, values, in_dbc_range)
    monitor.take_fault_flags()
    assert monitor.can_valid <= monitor.all_valid


@pytest.mark.parametrize("message_name", ALL_NAMES)
def test_the_fuzz_strategy_reaches_accepted_frames(message_name):
    """Guard against a vacuous property: a random payload with a correct CRC is often
    in range, so OK results really are checked above."""
    frame_id = CODEC.frame_id(message_name)
    statuses = set()
    for seed in range(200):
        data = bytearray(seed.to_bytes(1, "little") * 8)
        data[1] = (data[1] & 0xF0) | (seed % 15)
        e2e.protect(data, E2E_TABLE[message_name])
        statuses.add(CODEC.decode(frame_id, bytes(data)).status)
    assert FrameStatus.OK in statuses
