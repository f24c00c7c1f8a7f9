"""The NatNet client's UDP sockets: unicast command socket and multicast data socket.

Unicast: one socket, bound to an ephemeral port on the local interface, sends commands to
Motive's command port and receives everything back on it, frames included (Motive streams to the
address a client connected from). Multicast: frames arrive on a second socket that joins the
group on the data port; commands and their answers still use the first.
"""

from __future__ import annotations

import socket


def multicast_membership(group: str, interface: str) -> bytes:
    """The ``ip_mreq`` for ``IP_ADD_MEMBERSHIP``: group address, then local interface (0.0.0.0: any)."""
    return socket.inet_aton(group) + socket.inet_aton(interface)


def open_command_socket(local_address: str, timeout_s: float) -> socket.socket:
    """A UDP socket on an ephemeral port of ``local_address``, reads timing out after ``timeout_s`` [s]."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.bind((local_address, 0))
        sock.settimeout(timeout_s)
    except OSError:
        sock.close()
        raise
    return sock


def open_multicast_socket(group: str, local_address: str, data_port: int, timeout_s: float) -> socket.socket:
    """A UDP socket on ``data_port`` that has joined ``group`` on the interface ``local_address``.

    Raises:
        OSError: the port cannot be bound or the group not joined (no multicast route, ...).
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        # Other NatNet clients on this PC listen on the same port.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        # Bind the port on every interface (Windows cannot bind a group address); the client drops
        # whatever does not come from the server.
        sock.bind(("", data_port))
        sock.setsockopt(
            socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, multicast_membership(group, local_address)
        )
        sock.settimeout(timeout_s)
    except OSError:
        sock.close()
        raise
    return sock
