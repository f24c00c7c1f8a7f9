"""Zenoh for tests: loopback endpoints and a hermetic session config.

A test session must never find, or be found by, anything else on the machine or the network: peer
mode, multicast and gossip scouting off, and only the explicit ``tcp/127.0.0.1:<port>`` endpoints.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from daemon.config.models import ZenohConfig
from daemon.report.zenoh_session import zenoh_config

from .realtime import LOOPBACK, free_port


def loopback_endpoint(port: int | None = None) -> str:
    """A Zenoh endpoint ``tcp/127.0.0.1:<port>``, on a free port when ``port`` is None."""
    return f"tcp/{LOOPBACK}:{free_port() if port is None else port}"


def hermetic_config(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> Any:
    """A ``zenoh.Config`` that talks only to the given loopback endpoints.

    Args:
        listen: endpoints to listen on (none: the session only connects).
        connect: endpoints to connect to.

    Returns:
        The ``zenoh.Config``.
    """
    for endpoint in (*listen, *connect):
        if not endpoint.startswith(f"tcp/{LOOPBACK}:"):
            raise ValueError(f"{endpoint!r}: test sessions use tcp/{LOOPBACK}:<port> only")
    # The daemon's own builder (peer, no multicast, no gossip, explicit endpoints even when empty).
    return zenoh_config(ZenohConfig(mode="peer", listen=tuple(listen), connect=tuple(connect)))
