"""Open a python-can bus from a small configuration mapping, with no hidden configuration.

``open_bus(cfg)`` always passes ``interface`` and ``channel`` explicitly and calls
python-can with ``ignore_config=True``: environment variables (``CAN_INTERFACE``...)
and files (``~/.canrc``, ``/etc/can.conf``) are never read.

Configuration keys:

``interface``
    ``socketcan``, ``udp_multicast`` or ``virtual`` (python-can's legacy ``bustype`` is
    accepted as an alias).
``channel``
    socketcan: the device (``vcan0``), required. udp_multicast: an IPv4 multicast group,
    default ``239.74.163.2``. virtual: any name, default ``antishuffle``.
``port``
    udp_multicast only: UDP port, default 43113.
``receive_own_messages``
    socketcan and virtual; refused for udp_multicast, which always delivers a sender's
    own frames back to it (filter them on receive, e.g. with ``exact_id_filters``).
``fd``
    must be false: the bus is classic CAN.
``can_filters``
    python-can filter list, passed through.

Any other key (``bitrate``, ``rx_queue_size``, ``hop_limit``...) is passed through to the
python-can bus class, so a section of a ``can.ini`` file works as it is: string values
are converted the way python-can converts them (``"500000"`` -> 500000, ``"True"`` ->
True).

``udp_multicast`` is opened only inside a network namespace that has no interface but
``lo`` (e.g. ``unshare -n`` with ``lo`` up and the route ``224.0.0.0/4 dev lo``), so
that frames never leave the machine.
"""

from __future__ import annotations

import socket
from collections.abc import Iterable, Mapping
from typing import Any

import can
import can.util

from antishuffle.errors import BusConfigError, NamespaceError
from antishuffle.netns import UDP_MULTICAST_DEFAULT_GROUP, udp_multicast_group_problem

SUPPORTED_INTERFACES = ("socketcan", "udp_multicast", "virtual")
UDP_MULTICAST_DEFAULT_PORT = 43113
VIRTUAL_DEFAULT_CHANNEL = "antishuffle"
STANDARD_ID_MASK = 0x7FF

_BOOLEAN_KEYS = ("fd", "receive_own_messages")


def non_loopback_interfaces() -> list[str]:
    """Names of the network interfaces of this process's namespace other than ``lo``.

    Uses ``socket.if_nameindex()``: under ``unshare -n`` ``/sys/class/net`` still lists
    the host's interfaces.
    """
    return [name for _index, name in socket.if_nameindex() if name != "lo"]


def require_loopback_only_namespace() -> None:
    """Raise ``NamespaceError`` unless the namespace has no interface but ``lo``."""
    others = non_loopback_interfaces()
    if others:
        raise NamespaceError(
            "udp_multicast is only opened in a network namespace whose only interface is "
            f"'lo', but this one also has {others}: run the command inside scripts/in-private-netns "
            "(`unshare -n` with lo up and the route 224.0.0.0/4 dev lo)"
        )


def exact_id_filters(frame_ids: Iterable[int]) -> list[dict[str, Any]]:
    """python-can ``can_filters`` accepting exactly the given 11-bit ids."""
    return [{"can_id": frame_id, "can_mask": STANDARD_ID_MASK, "extended": False}
            for frame_id in frame_ids]


def _as_bool(key: str, value: object) -> bool:
    if isinstance(value, str):
        value = can.util.cast_from_string(value)
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    raise BusConfigError(f"{key} must be true or false, got {value!r}")


def bus_kwargs(cfg: Mapping[str, Any], *, receive_fd: bool = False) -> dict[str, Any]:
    """The keyword arguments ``open_bus`` passes to ``can.Bus`` for ``cfg``, validated.

    The nodes speak classic CAN (``fd`` in ``cfg`` is refused); ``receive_fd`` opens a
    socketcan or udp_multicast bus that also receives CAN FD frames, for a logger that records
    whatever is on the bus (on a classic bus python-can drops them unseen).
    Pure: it does not look at the network (``open_bus`` checks the namespace).
    """
    options = {key: (can.util.cast_from_string(value)
                     if isinstance(value, str) and key not in ("channel", "interface")
                     else value)
               for key, value in cfg.items() if key != "bustype"}
    interface = options.pop("interface", None) or cfg.get("bustype")
    if interface not in SUPPORTED_INTERFACES:
        raise BusConfigError(
            f"interface must be one of {list(SUPPORTED_INTERFACES)}, got {interface!r}")
    for key in _BOOLEAN_KEYS:
        if key in options:
            options[key] = _as_bool(key, options[key])
    if options.get("fd", False):
        raise BusConfigError("fd must be false: the antishuffle bus is classic CAN")
    options.pop("fd", None)

    channel = options.pop("channel", None)
    if interface == "socketcan":
        if not channel:
            raise BusConfigError("socketcan needs a channel, e.g. 'vcan0'")
        options["fd"] = receive_fd
    elif interface == "udp_multicast":
        channel = channel or UDP_MULTICAST_DEFAULT_GROUP
        problem = udp_multicast_group_problem(str(channel))
        if problem is not None:
            raise BusConfigError(f"udp_multicast channel {problem}")
        if options.pop("receive_own_messages", False):
            raise BusConfigError(
                "udp_multicast always delivers a sender's own frames back to it; "
                "receive_own_messages must be false (filter own ids on receive)")
        options.setdefault("port", UDP_MULTICAST_DEFAULT_PORT)
        options["fd"] = receive_fd
    else:  # virtual: classic CAN is python-can's default protocol
        channel = channel or VIRTUAL_DEFAULT_CHANNEL
    return {"interface": interface, "channel": channel, **options}


def open_bus(cfg: Mapping[str, Any], *, receive_fd: bool = False) -> can.BusABC:
    """Open the bus ``cfg`` describes (see the module doc). The caller owns it: use it
    as a context manager or call ``shutdown()``.

    Raises ``BusConfigError`` for a bad configuration and ``NamespaceError`` for
    ``udp_multicast`` outside a loopback-only namespace.
    """
    kwargs = bus_kwargs(cfg, receive_fd=receive_fd)
    if kwargs["interface"] == "udp_multicast":
        require_loopback_only_namespace()
    return can.Bus(ignore_config=True, **kwargs)
