"""Opening the arm's bus with python-can: the one place both ends choose its arguments.

``udp_multicast`` (the emulated bench) binds every bus to the wildcard address, so Linux hands
a socket every group's datagrams on its port: two benches on one host would hear each other.
Each group therefore gets its own port from its last two octets: x.x.a.b uses
20000 + (256 a + b) mod 45000.
"""

from __future__ import annotations

import ipaddress

UDP_PORT_BASE = 20000


def bus_kwargs(interface: str, channel: str) -> dict:
    """python-can's ``can.Bus`` arguments for ``interface`` on ``channel``.

    Raises
    ------
    ValueError
        A udp_multicast channel that is not a multicast address.
    """
    kwargs = {"interface": interface, "channel": channel}
    if interface == "udp_multicast":
        try:
            group = ipaddress.ip_address(channel)
        except ValueError:
            raise ValueError(f"udp_multicast channel '{channel}' is not an IP address") from None
        if not group.is_multicast:
            raise ValueError(f"udp_multicast channel '{channel}' is not a multicast address")
        kwargs["port"] = UDP_PORT_BASE + int(group) % 65536 % 45000
        kwargs["receive_own_messages"] = False
    return kwargs


def open_bus(interface: str, channel: str):
    """The bus (``RuntimeError`` naming the interface, the channel and the cause on failure)."""
    import can
    try:
        return can.Bus(**bus_kwargs(interface, channel))
    except Exception as e:   # python-can raises many kinds (OSError, CanInterfaceNotImplementedError, ...)
        raise RuntimeError(f"cannot open the bus {interface} {channel}: {e}") from None
