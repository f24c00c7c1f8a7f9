"""Test helpers for Zenoh: a free loopback port and a hermetic session config.

A test session must never find, or be found by, anything else on the machine or the network: peer
mode, multicast and gossip scouting off, and only the explicit ``tcp/127.0.0.1:<port>`` endpoints.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Sequence
from typing import Any

from daemon.config.models import ZenohConfig
from daemon.report.zenoh_session import zenoh_config

LOOPBACK = "127.0.0.1"
POLL_TIMEOUT_S = 5.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bound to port 0, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((LOOPBACK, 0))
        return int(probe.getsockname()[1])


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


def wait_until(
    condition: Callable[[], bool], what: str, timeout_s: float = POLL_TIMEOUT_S, poll_s: float = 0.01
) -> None:
    """Poll ``condition`` every ``poll_s`` [s] until it holds; fail naming ``what`` after
    ``timeout_s`` [s] (wall time)."""
    deadline_s = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


def wait_for_count(
    count: Callable[[], int], expected: int, quiet_s: float = 0.3, timeout_s: float = POLL_TIMEOUT_S
) -> int:
    """Wait until ``count()`` reaches ``expected``, or stops growing for ``quiet_s`` [s].

    For streams that may lose messages (DROP congestion control): waiting for all of them would
    then last the whole timeout. Returns the last count.
    """
    deadline_s = time.monotonic() + timeout_s
    last = count()
    last_change_s = time.monotonic()
    while last < expected and time.monotonic() < deadline_s:
        time.sleep(0.01)
        current = count()
        if current != last:
            last, last_change_s = current, time.monotonic()
        elif time.monotonic() - last_change_s >= quiet_s:
            break
    return last
