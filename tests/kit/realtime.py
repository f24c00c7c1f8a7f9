"""Waiting in real time, for what runs beside the test: threads, processes, sockets, Zenoh.

Everything on the daemon's own clock is a :class:`daemon.clock.SimulatedClock` instead; these
helpers are for what a simulated clock cannot move (a reader thread, a child process, a route
through a Zenoh router), and bound every wait so that a broken test fails instead of hanging.
"""

from __future__ import annotations

import socket
import subprocess
import time
from collections.abc import Callable

LOOPBACK = "127.0.0.1"
POLL_TIMEOUT_S = 5.0

# For a daemon on the real clock in a test that is not about these limits: on a loaded two-core
# test machine a thread can be starved for more than the default 50 ms body limit or the 100 ms
# watchdog, and every stop latches (the participant never re-arms). The limits themselves have
# their own tests on the simulated clock.
REAL_CLOCK_BODY_AGE_LIMITS = {"decelerate_s": 0.5, "zero_s": 1.0, "lost_s": 5.0}
"""``inputs.body_age_limits`` for real-clock runs [s]."""
REAL_CLOCK_WATCHDOG_TIMEOUT_S = 1.0
"""``safety.watchdog_timeout_s`` for real-clock runs [s]."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bound to port 0, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((LOOPBACK, 0))
        return int(probe.getsockname()[1])


def wait_until(
    condition: Callable[[], bool],
    what: str,
    timeout_s: float = POLL_TIMEOUT_S,
    poll_s: float = 0.01,
    *,
    action: Callable[[], object] | None = None,
    process: subprocess.Popen[str] | None = None,
) -> None:
    """Poll ``condition`` every ``poll_s`` [s] until it holds; fail naming ``what`` after
    ``timeout_s`` [s] of wall time.

    Args:
        condition: what to wait for (called from this thread).
        what: named in the failure.
        timeout_s: the bound [s]; generous, since a loaded machine only makes the wait longer.
        poll_s: the pause between polls [s] (0.2 ms where a loop waits on it every tick).
        action: done before every pause (publish again, say, until a route exists).
        process: a child process that must stay alive meanwhile: its exit fails at once, with
            its output.
    """
    deadline_s = time.monotonic() + timeout_s
    while not condition():
        if process is not None and process.poll() is not None:
            raise AssertionError(
                f"the process exited ({process.returncode}) while waiting for {what}: {process.communicate()}"
            )
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        if action is not None:
            action()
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
