"""sd_notify without libsystemd: readiness, status, stopping and watchdog pings to systemd.

Under ``Type=notify`` systemd passes ``$NOTIFY_SOCKET`` (an AF_UNIX datagram socket: a path, or
``@name`` for the abstract namespace) and, with ``WatchdogSec=``, ``$WATCHDOG_USEC`` and
``$WATCHDOG_PID``. Each message is one datagram of ``KEY=VALUE`` lines (sd_notify(3)).

The control loop pings :meth:`SystemdNotifier.watchdog` every tick; the notifier sends
``WATCHDOG=1`` at most every half interval, so a healthy loop keeps systemd's watchdog fed and a
stalled one lets it expire. Outside systemd (no ``$NOTIFY_SOCKET``) every method is a no-op.
Nothing here raises on the control path: a send error is logged once and counted.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

LOGGER = logging.getLogger("bodylink.systemd")


def _socket_address(value: str) -> str | None:
    """The address to ``sendto`` for a ``$NOTIFY_SOCKET`` value (None if unsupported)."""
    if value.startswith("@"):
        # Abstract namespace: a leading NUL byte, no file behind it.
        return "\0" + value[1:]
    if value.startswith("/"):
        return value
    return None  # e.g. "vsock:..." (a VM's host): not needed for this daemon


def _parse_interval_s(usec: str | None) -> float | None:
    if usec is None:
        return None
    try:
        value = int(usec)
    except ValueError:
        LOGGER.warning("ignoring WATCHDOG_USEC=%r: not an integer", usec)
        return None
    if value <= 0:
        return None
    return value / 1e6


class SystemdNotifier:
    """Sends sd_notify messages to the service manager, or nothing when there is none.

    Args:
        notify_socket: the ``$NOTIFY_SOCKET`` value (None: no service manager listens).
        watchdog_usec: the ``$WATCHDOG_USEC`` value [us] (None: no watchdog).
        watchdog_pid: the ``$WATCHDOG_PID`` value (None: the pings are for this process).

    Attributes:
        errors: sends that failed.
        sent: datagrams sent.
    """

    def __init__(
        self,
        notify_socket: str | None,
        watchdog_usec: str | None = None,
        watchdog_pid: str | None = None,
    ) -> None:
        self._address = _socket_address(notify_socket) if notify_socket else None
        if notify_socket and self._address is None:
            LOGGER.warning("NOTIFY_SOCKET=%r is neither a path nor @abstract: not notifying", notify_socket)
        interval_s = _parse_interval_s(watchdog_usec)
        # WATCHDOG_PID names the process the pings are expected from (sd_watchdog_enabled(3)):
        # a child that inherited the environment must not feed its parent's watchdog.
        if interval_s is not None and watchdog_pid is not None and watchdog_pid != str(os.getpid()):
            interval_s = None
        self._watchdog_interval_s = interval_s
        self._socket: socket.socket | None = None
        self._last_ping_s: float | None = None
        self.errors = 0
        self.sent = 0

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] = os.environ) -> SystemdNotifier:
        """A notifier for what systemd set: ``NOTIFY_SOCKET``, ``WATCHDOG_USEC``, ``WATCHDOG_PID``."""
        return cls(environ.get("NOTIFY_SOCKET"), environ.get("WATCHDOG_USEC"), environ.get("WATCHDOG_PID"))

    @property
    def enabled(self) -> bool:
        """A service manager listens (messages are sent)."""
        return self._address is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """systemd's watchdog interval [s]; None without ``WatchdogSec=`` or when it is another PID's."""
        return self._watchdog_interval_s if self.enabled else None

    # -- messages ------------------------------------------------------------------------------

    def ready(self, status: str | None = None) -> bool:
        """Start-up is complete (``READY=1``): systemd's start job ends here under Type=notify."""
        return self._send("READY=1" if status is None else f"READY=1\nSTATUS={_one_line(status)}")

    def stopping(self, status: str | None = None) -> bool:
        """Shutdown has begun (``STOPPING=1``)."""
        return self._send("STOPPING=1" if status is None else f"STOPPING=1\nSTATUS={_one_line(status)}")

    def status(self, text: str) -> bool:
        """A free-form status line (``STATUS=``), shown by ``systemctl status``."""
        return self._send(f"STATUS={_one_line(text)}")

    def watchdog(self, now_s: float | None = None) -> bool:
        """Feed systemd's watchdog, at most every half of its interval.

        Args:
            now_s: the current time [s] on a monotonic clock (``time.monotonic()`` if None). Pass
                real time, never a simulated loop clock.

        Returns:
            True if a ``WATCHDOG=1`` was sent by this call.
        """
        interval_s = self.watchdog_interval_s
        if interval_s is None:
            return False
        now = time.monotonic() if now_s is None else now_s
        if self._last_ping_s is not None and now - self._last_ping_s < 0.5 * interval_s:
            return False
        # Stamped even if the send fails: a broken socket is not retried at the tick rate.
        self._last_ping_s = now
        return self._send("WATCHDOG=1")

    def close(self) -> None:
        """Close the socket (a later message opens a new one)."""
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> SystemdNotifier:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- internals -----------------------------------------------------------------------------

    def _send(self, message: str) -> bool:
        if self._address is None:
            return False
        try:
            if self._socket is None:
                self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                # Non-blocking: a full receive queue must drop a notification, not stall the loop.
                self._socket.setblocking(False)
            self._socket.sendto(message.encode("utf-8"), self._address)
        except OSError as error:
            self.errors += 1
            if self.errors == 1:
                LOGGER.warning(
                    "sd_notify to %r failed (%s); further failures are only counted", self._address, error
                )
            self.close()
            return False
        self.sent += 1
        return True


def _one_line(text: str) -> str:
    # A newline would start a new KEY=VALUE assignment in the datagram.
    return " ".join(text.splitlines())
