"""The XCP command processor on raw packets: connection rules, seed & key, memory access,
DAQ allocation and the DTOs of an event."""

from __future__ import annotations

import struct

import pytest

from antishuffle.xcp.protocol import PID_ERR, PID_RES, ErrorCode, Resource, XcpError
from antishuffle.xcp.seed_key import KeyFileError, compute_key, load_secret, write_secret
from antishuffle.xcp.slave import INTERNAL_EXTENSION, EventChannel, SlaveConfig, XcpSlave

SECRET = bytes(range(32))
BASE = 0x1000


class Ram:
    """64 bytes at BASE; a write of a negative FLOAT64 is refused (a 'limit')."""

    def __init__(self) -> None:
        self.data = bytearray(64)
        self.resets = 0
        self.writes: list[tuple[int, bytes, str]] = []

    def read(self, address, extension, length):
        if extension != 0 or address < BASE or address + length > BASE + len(self.data):
            raise XcpError(ErrorCode.ERR_ACCESS_DENIED)
        return bytes(self.data[address - BASE:address - BASE + length])

    def write(self, address, extension, data, source):
        if len(data) == 8 and struct.unpack("<d", data)[0] < 0:
            raise XcpError(ErrorCode.ERR_OUT_OF_RANGE, "negative")
        self.read(address, extension, len(data))
        self.data[address - BASE:address - BASE + len(data)] = data
        self.writes.append((address, bytes(data), source))

    def reset(self):
        self.resets += 1


def make(max_cto=8, max_dto=8, secret=SECRET):
    ram = Ram()
    slave = XcpSlave(SlaveConfig(max_cto, max_dto, (EventChannel("20 ms cycle", 20),), "test slave", "ecu",
                                 secret=secret), ram, clock_us=lambda: 123456)
    return slave, ram


def ok(slave, *packet):
    responses = slave.handle(bytes(packet))
    assert len(responses) == 1 and responses[0][0] == PID_RES, responses
    return responses[0]


def err(slave, *packet):
    responses = slave.handle(bytes(packet))
    assert len(responses) == 1 and responses[0][0] == PID_ERR, responses
    return ErrorCode(responses[0][1])


def connected(max_cto=8, max_dto=8):
    slave, ram = make(max_cto, max_dto)
    ok(slave, 0xFF, 0)
    return slave, ram


def unlock(slave, resource):
    seed_reply = ok(slave, 0xF8, 0, resource)
    length = seed_reply[1]
    seed = seed_reply[2:2 + length]
    assert len(seed) == length
    key = compute_key(SECRET, resource, seed)
    return ok(slave, 0xF7, len(key), *key)


def read_string(slave, length):
    """UPLOAD ``length`` bytes from the MTA in packets of at most MAX_CTO - 1."""
    text = b""
    while len(text) < length:
        text += ok(slave, 0xF5, min(7, length - len(text)))[1:]
    return text


def set_mta(slave, address, extension=0):
    ok(slave, 0xF6, 0, 0, extension, *struct.pack("<I", address))


def test_connect_announces_resources_byte_order_and_sizes():
    slave, ram = make(max_cto=8, max_dto=8)
    assert slave.handle(bytes([0xFD])) == []          # not connected: ignored, not answered
    reply = ok(slave, 0xFF, 0)
    assert reply[1] == Resource.CAL_PAG | Resource.DAQ
    assert reply[2] & 0x01 == 0 and reply[2] & 0x06 == 0   # Intel, byte granularity
    assert reply[3] == 8 and struct.unpack_from("<H", reply, 4)[0] == 8
    status = ok(slave, 0xFD)
    assert status[2] == Resource.CAL_PAG | Resource.DAQ   # both locked after CONNECT
    assert ram.resets >= 1


def test_unknown_command_and_short_packet_are_errors_not_crashes():
    slave, _ = connected()
    assert err(slave, 0xC9) == ErrorCode.ERR_CMD_UNKNOWN
    assert err(slave, 0xF6, 0) == ErrorCode.ERR_CMD_SYNTAX          # SET_MTA without an address
    assert err(slave, 0xFC) == ErrorCode.ERR_CMD_SYNCH              # SYNCH's answer


def test_seed_and_key_unlocks_one_resource_at_a_time():
    slave, _ = connected()
    assert err(slave, 0xF7, 6, *bytes(6)) == ErrorCode.ERR_SEQUENCE    # UNLOCK before GET_SEED
    status = unlock(slave, Resource.CAL_PAG)
    assert status[1] == Resource.DAQ                                   # DAQ still locked
    assert ok(slave, 0xF8, 0, Resource.CAL_PAG)[1] == 0                # unlocked: seed length 0
    assert unlock(slave, Resource.DAQ)[1] == 0


def test_a_wrong_key_disconnects():
    slave, _ = connected()
    seed = ok(slave, 0xF8, 0, Resource.CAL_PAG)
    assert err(slave, 0xF7, seed[1], *bytes(seed[1])) == ErrorCode.ERR_ACCESS_LOCKED
    assert not slave.connected
    assert slave.handle(bytes([0xFD])) == []


def test_seeds_are_fresh_and_as_long_as_one_response_carries():
    slave, _ = connected(max_cto=8)
    seeds = {bytes(ok(slave, 0xF8, 0, Resource.CAL_PAG)[2:]) for _ in range(5)}
    assert len(seeds) == 5 and all(len(s) == 6 for s in seeds)
    slave, _ = connected(max_cto=255, max_dto=1400)
    assert ok(slave, 0xF8, 0, Resource.DAQ)[1] == 16


def test_upload_is_open_download_needs_cal_pag():
    slave, ram = connected()
    ram.data[0:8] = struct.pack("<d", 0.04)
    set_mta(slave, BASE)
    assert ok(slave, 0xF5, 7)[1:] == ram.data[0:7]
    assert ok(slave, 0xF4, 1, 0, 0, *struct.pack("<I", BASE + 7))[1:] == ram.data[7:8]
    assert err(slave, 0xF5, 8) == ErrorCode.ERR_OUT_OF_RANGE       # more than MAX_CTO - 1
    set_mta(slave, BASE)
    assert err(slave, 0xF0, 2, 1, 2) == ErrorCode.ERR_ACCESS_LOCKED
    unlock(slave, Resource.CAL_PAG)
    set_mta(slave, BASE + 16)
    ok(slave, 0xF0, 2, 0xAA, 0xBB)
    ok(slave, 0xF0, 1, 0xCC)                       # the MTA moved on by 2
    assert ram.data[16:19] == b"\xaa\xbb\xcc"
    set_mta(slave, 0x9000)
    assert err(slave, 0xF0, 1, 0) == ErrorCode.ERR_ACCESS_DENIED
    assert slave.refused_writes == 2         # the locked one and the unmapped one


def test_a_refused_write_is_answered_with_the_memorys_error_code():
    slave, ram = connected(max_cto=255, max_dto=1400)
    unlock(slave, Resource.CAL_PAG)
    set_mta(slave, BASE)
    assert err(slave, 0xF0, 8, *struct.pack("<d", -1.0)) == ErrorCode.ERR_OUT_OF_RANGE
    assert ram.data[0:8] == bytes(8)
    ok(slave, 0xED, 8, 0, 0, *struct.pack("<I", BASE), *struct.pack("<d", 2.5))   # SHORT_DOWNLOAD
    assert struct.unpack_from("<d", ram.data, 0)[0] == 2.5


def test_get_id_points_the_mta_at_the_identification():
    slave, _ = connected()
    reply = ok(slave, 0xFA, 0)
    assert read_string(slave, struct.unpack_from("<I", reply, 4)[0]) == b"test slave"
    reply = ok(slave, 0xFA, 1)
    assert read_string(slave, struct.unpack_from("<I", reply, 4)[0]) == b"ecu"


def test_identification_strings_are_read_only():
    slave, _ = connected()
    unlock(slave, Resource.CAL_PAG)
    set_mta(slave, 0, INTERNAL_EXTENSION)
    assert err(slave, 0xF0, 1, 0x41) == ErrorCode.ERR_WRITE_PROTECTED


def _configure_one_list(slave, entries, timestamp=True, prescaler=1):
    unlock(slave, Resource.DAQ)
    ok(slave, 0xD6)
    ok(slave, 0xD5, 0, 1, 0)
    ok(slave, 0xD4, 0, 0, 0, len(entries))
    for odt, odt_entries in enumerate(entries):
        ok(slave, 0xD3, 0, 0, 0, odt, len(odt_entries))
    for odt, odt_entries in enumerate(entries):
        ok(slave, 0xE2, 0, 0, 0, odt, 0)
        for address, size in odt_entries:
            ok(slave, 0xE1, 0xFF, size, 0, *struct.pack("<I", address))
    ok(slave, 0xE0, 0x10 if timestamp else 0, 0, 0, 0, 0, prescaler, 0)


def test_daq_allocation_follows_the_xcp_sequence():
    slave, _ = connected()
    unlock(slave, Resource.DAQ)
    ok(slave, 0xD6)
    assert err(slave, 0xD4, 0, 0, 0, 1) == ErrorCode.ERR_SEQUENCE        # ALLOC_ODT before ALLOC_DAQ
    assert err(slave, 0xD5, 0, 99, 0) == ErrorCode.ERR_MEMORY_OVERFLOW
    ok(slave, 0xD5, 0, 1, 0)
    ok(slave, 0xD4, 0, 0, 0, 1)
    ok(slave, 0xD3, 0, 0, 0, 0, 2)
    ok(slave, 0xE2, 0, 0, 0, 0, 0)
    assert err(slave, 0xE1, 0xFF, 4, 0, *struct.pack("<I", 0x9000)) == ErrorCode.ERR_ACCESS_DENIED
    assert err(slave, 0xDE, 1, 0, 0) == ErrorCode.ERR_DAQ_CONFIG          # entries unwritten, no mode


def test_daq_dtos_carry_pid_timestamp_and_the_sampled_bytes():
    slave, ram = connected()
    ram.data[0:4] = b"\x01\x02\x03\x04"
    ram.data[8:15] = bytes(range(10, 17))
    # ODT 0: PID + timestamp + 3 bytes; ODT 1: PID + 7 bytes
    _configure_one_list(slave, [[(BASE, 3)], [(BASE + 8, 7)]])
    assert err(slave, 0xE0, 0x02, 0, 0, 0, 0, 1, 0) == ErrorCode.ERR_MODE_NOT_VALID   # STIM
    assert ok(slave, 0xDE, 2, 0, 0)[1] == 0          # select; first PID 0
    assert slave.sample(0, 1000) == []               # selected is not running
    ok(slave, 0xDD, 1)                               # start selected
    assert slave.daq_running and ok(slave, 0xFD)[1] & 0x40
    dtos = slave.sample(0, 0x01020304)
    assert dtos == [bytes([0]) + struct.pack("<I", 0x01020304) + b"\x01\x02\x03", bytes([1]) + bytes(range(10, 17))]
    assert slave.sample(1, 0) == []                  # other event channel
    ok(slave, 0xDD, 0)
    assert slave.sample(0, 0) == [] and not slave.daq_running


def test_an_odt_larger_than_max_dto_is_refused_at_start():
    slave, _ = connected()
    _configure_one_list(slave, [[(BASE, 4)]])         # 1 + 4 timestamp + 4 > 8
    assert err(slave, 0xDE, 1, 0, 0) == ErrorCode.ERR_DAQ_CONFIG


def test_prescaler_sends_every_nth_event():
    slave, _ = connected()
    _configure_one_list(slave, [[(BASE, 2)]], timestamp=False, prescaler=3)
    ok(slave, 0xDE, 1, 0, 0)
    sent = [bool(slave.sample(0, t)) for t in range(9)]
    assert sent == [True, False, False] * 3


def test_event_info_names_the_20_ms_cycle():
    slave, _ = connected()
    reply = ok(slave, 0xD7, 0, 0, 0)
    assert reply[1] & 0x04 and reply[4] == 20 and reply[5] == 6      # DAQ, 20 x 1 ms
    assert read_string(slave, reply[3]) == b"20 ms cycle"
    assert err(slave, 0xD7, 0, 1, 0) == ErrorCode.ERR_OUT_OF_RANGE


def test_disconnect_stops_daq_and_locks_again():
    slave, _ = connected()
    _configure_one_list(slave, [[(BASE, 2)]], timestamp=False)
    ok(slave, 0xDE, 1, 0, 0)
    ok(slave, 0xFE)
    assert not slave.connected and not slave.daq_running
    ok(slave, 0xFF, 0)
    assert ok(slave, 0xFD)[2] == Resource.CAL_PAG | Resource.DAQ


def test_without_a_secret_nothing_unlocks():
    slave, _ = make(secret=None)
    ok(slave, 0xFF, 0)
    seed = ok(slave, 0xF8, 0, Resource.CAL_PAG)
    key = compute_key(SECRET, Resource.CAL_PAG, seed[2:])
    assert err(slave, 0xF7, len(key), *key) == ErrorCode.ERR_ACCESS_LOCKED


def test_the_key_file(tmp_path):
    path = tmp_path / "xcp.key"
    write_secret(path)
    assert len(load_secret(path)) == 32
    with pytest.raises(FileExistsError):
        write_secret(path)
    path.chmod(0o644)
    with pytest.raises(KeyFileError, match="chmod 600"):
        load_secret(path)
    with pytest.raises(KeyFileError, match="gen-xcp-key"):
        load_secret(tmp_path / "missing.key")
    bad = tmp_path / "bad.key"
    bad.write_text("zz")
    bad.chmod(0o600)
    with pytest.raises(KeyFileError, match="hex"):
        load_secret(bad)


def test_the_key_algorithm_is_the_documented_hmac():
    import hashlib
    import hmac

    seed = bytes.fromhex("00112233445566778899aabbccddeeff")
    expected = hmac.new(SECRET, b"\x01" + seed, hashlib.sha256).digest()[:16]
    assert compute_key(SECRET, 0x01, seed) == expected
    assert compute_key(SECRET, 0x04, seed) != expected
