"""Sessions stay on loopback: scouting forced off, non-loopback endpoints rejected, closed once."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from telemetry_helpers import free_port

from antishuffle.telemetry.session import (
    SHIPPED_CONFIG_NAMES,
    TelemetryConfigError,
    TelemetryConnectError,
    endpoint_problem,
    load_config,
    open_session,
    shipped_config,
    zenoh_message,
)


def write_config(tmp_path: Path, body: str, name: str = "telemetry.json5") -> Path:
    path = tmp_path / name
    path.write_text(body)
    return path


def get(config, key: str):
    return json.loads(config.get_json(key))


@pytest.mark.parametrize("endpoint", [
    "tcp/127.0.0.1:7447", "tcp/127.3.2.1:0", "udp/127.0.0.1:7447", "tcp/[::1]:7447",
    "tls/127.0.0.1:7447", "ws/127.0.0.1:8000", "tcp/127.0.0.1:7447#iface=lo",
    "unixsock-stream//tmp/antishuffle.sock", "unixpipe/antishuffle",
])
def test_loopback_endpoints_are_accepted(endpoint):
    assert endpoint_problem(endpoint) is None


@pytest.mark.parametrize(("endpoint", "why"), [
    ("tcp/0.0.0.0:7447", "every interface"),
    ("tcp/[::]:0", "every interface"),
    ("tcp/192.168.1.20:7447", "not a loopback"),
    ("udp/224.0.0.224:7446", "not a loopback"),
    ("tcp/[fe80::1%eth0]:7447", "not a loopback"),
    ("tcp/localhost:7447", "not an IP literal"),
    ("serial//dev/ttyUSB0#baudrate=115200", "not a loopback transport"),
    ("vsock/2:7447", "not a loopback transport"),
    ("tcp/127.0.0.1", "no port"),
    ("garbage", "not of the form"),
])
def test_other_endpoints_are_rejected_with_a_reason(endpoint, why):
    assert why in endpoint_problem(endpoint)


@pytest.mark.parametrize(("section", "value", "key"), [
    ("listen", '["tcp/0.0.0.0:7447"]', "listen/endpoints"),
    ("connect", '["tcp/127.0.0.1:7447", "tcp/10.0.0.5:7447"]', "connect/endpoints"),
    ("listen", '{ peer: ["tcp/127.0.0.1:0"], router: ["tcp/192.168.0.1:7447"] }', "listen/endpoints/router"),
])
def test_a_non_loopback_endpoint_in_the_file_names_file_and_key(tmp_path, section, value, key):
    other = "connect" if section == "listen" else "listen"
    path = write_config(tmp_path, f"""
        // a config someone edited
        {{ mode: "peer", {section}: {{ endpoints: {value} }}, {other}: {{ endpoints: [] }} }}
    """)
    with pytest.raises(TelemetryConfigError) as excinfo:
        load_config(path)
    message = str(excinfo.value)
    assert str(path) in message
    assert f"{key}:" in message
    assert "not loopback-only" in message


def test_zenoh_default_listen_endpoint_is_rejected_with_a_hint(tmp_path):
    path = write_config(tmp_path, '{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }')
    with pytest.raises(TelemetryConfigError, match=r"listen/endpoints.*built-in default"):
        load_config(path)


def test_a_non_loopback_override_is_reported_as_coming_from_the_overrides():
    with pytest.raises(TelemetryConfigError, match=r"^overrides: connect/endpoints: endpoint 'tcp/10\.1\.1\.1:7447'"):
        load_config(shipped_config("peer-listen.json5"),
                    overrides={"connect/endpoints": ["tcp/10.1.1.1:7447"]})


def test_unknown_override_key_is_a_config_error():
    with pytest.raises(TelemetryConfigError, match=r"overrides: scouting\.multicast\.enabled"):
        load_config(shipped_config("peer-listen.json5"), overrides={"scouting.multicast.enabled": False})


def test_malformed_file_is_a_config_error_naming_the_file(tmp_path):
    path = write_config(tmp_path, "{ listen: ")
    with pytest.raises(TelemetryConfigError, match=str(path)):
        load_config(path)


def test_missing_file_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.json5"):
        load_config(tmp_path / "nothing.json5")


def _udp_socket_inodes() -> set[str]:
    """Inodes of this process's UDP sockets (Linux /proc)."""
    own = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            own.add(target[len("socket:["):-1])
    udp = set()
    for table in ("/proc/self/net/udp", "/proc/self/net/udp6"):
        if os.path.exists(table):
            with open(table) as f:
                udp |= {line.split()[9] for line in f.readlines()[1:]}
    return own & udp


def test_multicast_and_gossip_scouting_are_forced_off_even_if_the_file_enables_them(tmp_path):
    path = write_config(tmp_path, f"""{{
        mode: "peer",
        listen: {{ endpoints: ["tcp/127.0.0.1:{free_port()}"] }},
        connect: {{ endpoints: [] }},
        scouting: {{ multicast: {{ enabled: true, listen: true }}, gossip: {{ enabled: true }} }},
    }}""")
    config = load_config(path)
    assert get(config, "scouting/multicast/enabled") is False
    assert get(config, "scouting/gossip/enabled") is False
    # Only now that the config is known to be off: opening it creates no UDP socket at all
    # (multicast scouting would bind 224.0.0.224:7446).
    before = _udp_socket_inodes()
    with open_session(path) as session:
        assert not session.closed
        assert _udp_socket_inodes() - before == set()


def test_overrides_cannot_switch_scouting_back_on():
    config = load_config(shipped_config("peer-listen.json5"),
                         overrides={"scouting/multicast/enabled": True, "scouting/gossip/enabled": True})
    assert get(config, "scouting/multicast/enabled") is False
    assert get(config, "scouting/gossip/enabled") is False


@pytest.mark.parametrize("name", SHIPPED_CONFIG_NAMES)
def test_shipped_configs_are_loopback_only_and_turn_scouting_off_themselves(name):
    import zenoh

    raw = zenoh.Config.from_file(str(shipped_config(name)))  # as written, nothing forced
    assert get(raw, "scouting/multicast/enabled") is False
    assert get(raw, "scouting/gossip/enabled") is False
    config = load_config(shipped_config(name))
    endpoints = get(config, "listen/endpoints") + get(config, "connect/endpoints")
    assert endpoints == ["tcp/127.0.0.1:7447"]


def test_close_is_idempotent_and_the_session_is_unusable_afterwards(port):
    session = open_session(shipped_config("peer-listen.json5"),
                           overrides={"listen/endpoints": [f"tcp/127.0.0.1:{port}"]})
    with session:
        assert session.zenoh.zid() is not None
    assert session.closed
    session.close()
    session.close()
    with pytest.raises(RuntimeError, match="closed"):
        _ = session.zenoh


def test_a_python_router_session_opens_from_router_config(port):
    with open_session(shipped_config("router.json5"),
                      overrides={"listen/endpoints": [f"tcp/127.0.0.1:{port}"]}) as router:
        assert not router.closed


def test_a_client_with_nobody_to_connect_to_raises_a_connect_error(port):
    with pytest.raises(TelemetryConnectError, match=f"tcp/127.0.0.1:{port}") as info:
        open_session(shipped_config("client-connect.json5"),
                     overrides={"connect/endpoints": [f"tcp/127.0.0.1:{port}"], "connect/timeout_ms": 100})
    # no path into Zenoh's Rust sources (before: "... Timeout! at /root/.cargo/.../orchestrator.rs:388.")
    assert ".rs:" not in str(info.value) and ".cargo" not in str(info.value), str(info.value)


def test_zenoh_messages_lose_their_rust_source_paths():
    raw = ("Unable to connect to any of [Single(tcp/127.0.0.1:1)]. Timeout! at "
           "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/orchestrator.rs:388.")
    assert zenoh_message(Exception(raw)) == "Unable to connect to any of [Single(tcp/127.0.0.1:1)]. Timeout!"
    assert zenoh_message(Exception("Invalid key (at src/config.rs:12:5) in listen")) == "Invalid key in listen"
    assert zenoh_message(Exception("nothing to strip: a.rs is a file")) == "nothing to strip: a.rs is a file"
    bracketed = ("Can not create a new TCP listener bound to tcp/127.0.0.1:7447: [127.0.0.1:7447: Address already "
                 "in use (os error 98) at /root/.cargo/git/checkouts/zenoh-9c/cc8/io/zenoh-link-commons/src/tcp.rs:61.]")
    assert zenoh_message(Exception(bracketed)) == ("Can not create a new TCP listener bound to tcp/127.0.0.1:7447: "
                                                   "[127.0.0.1:7447: Address already in use (os error 98)]")
