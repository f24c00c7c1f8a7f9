"""Precise wake-ups on the event loop: a Linux timerfd on ``CLOCK_MONOTONIC``, read by the loop.

Event-loop timers are only good to about a millisecond (the selector's timeout is rounded up to
whole milliseconds), so a 1 kHz loop that sleeps with ``asyncio.sleep`` starts its ticks up to a
period late. A timerfd set to an absolute deadline (``TFD_TIMER_ABSTIME``) becomes readable at that
instant, to the kernel's high-resolution timer (no timer slack applies to it), and wakes the
loop's ``epoll_wait`` at once: the loop stays an ordinary asyncio loop (Zenoh callbacks, commands
and signal handlers run on it between ticks) and sleeps instead of spinning.

``CLOCK_MONOTONIC`` is the clock of ``time.monotonic`` on Linux, so deadlines are
``time.monotonic()`` values [s]. Python 3.13 has ``os.timerfd_create``; older versions call libc
through ctypes. Where neither works (not Linux), :func:`open_wake_timer` returns None and the caller
keeps its own sleep.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import math
import os
import sys
import time
import weakref
from typing import Any

CLOCK_MONOTONIC = 1
TFD_TIMER_ABSTIME = 1
TFD_NONBLOCK = os.O_NONBLOCK
TFD_CLOEXEC = getattr(os, "O_CLOEXEC", 0o2000000)
_NS_PER_S = 1_000_000_000


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


class _LibcTimerFd:
    """``timerfd_create`` / ``timerfd_settime`` through ctypes (Python < 3.13)."""

    def __init__(self) -> None:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        self._settime = libc.timerfd_settime
        self._settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
        create = libc.timerfd_create
        create.argtypes = [ctypes.c_int, ctypes.c_int]
        fd = int(create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC))
        if fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        self.fd = fd
        self._spec = _Itimerspec()  # reused: setting a deadline allocates nothing
        self._spec_ref = ctypes.byref(self._spec)

    def set_ns(self, deadline_ns: int) -> None:
        value = self._spec.it_value
        value.tv_sec, value.tv_nsec = divmod(deadline_ns, _NS_PER_S)
        if self._settime(self.fd, TFD_TIMER_ABSTIME, self._spec_ref, None) != 0:
            raise OSError(ctypes.get_errno(), "timerfd_settime failed")


class _OsTimerFd:
    """The same through ``os.timerfd_*`` (Python >= 3.13)."""

    def __init__(self) -> None:
        timerfd: Any = os
        self._timerfd = timerfd
        self.fd = int(timerfd.timerfd_create(CLOCK_MONOTONIC, flags=TFD_NONBLOCK | TFD_CLOEXEC))

    def set_ns(self, deadline_ns: int) -> None:
        self._timerfd.timerfd_settime_ns(self.fd, flags=TFD_TIMER_ABSTIME, initial=deadline_ns)


class WakeTimer:
    """One coroutine at a time sleeps until a ``time.monotonic()`` deadline on the running loop.

    The timerfd is registered with the loop once (again only if the loop changes) and set to each
    deadline; its expiry completes the sleeper's future. Not thread-safe: one event loop uses it.
    """

    name = "timerfd"

    def __init__(self, timer: _LibcTimerFd | _OsTimerFd) -> None:
        self._timer = timer
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiter: asyncio.Future[None] | None = None
        self._deadline_ns = 0
        self._closed = False
        self._finalizer = weakref.finalize(self, os.close, timer.fd)

    @property
    def busy(self) -> bool:
        """True while a coroutine sleeps on the timer (a second sleeper must sleep another way)."""
        return self._waiter is not None

    async def sleep_until(self, deadline_s: float) -> None:
        """Return once ``time.monotonic()`` has reached ``deadline_s`` [s]; never before it.

        Raises:
            RuntimeError: another coroutine is sleeping on this timer, or the timer is closed.
        """
        if self._closed:
            raise RuntimeError("the wake timer is closed")
        if self._waiter is not None:
            raise RuntimeError("the wake timer already has a sleeper")
        loop = asyncio.get_running_loop()
        self._attach(loop)
        # Rounded up: the timer never fires before the deadline, even by a nanosecond.
        self._deadline_ns = math.ceil(deadline_s * _NS_PER_S)
        waiter: asyncio.Future[None] = loop.create_future()
        self._waiter = waiter
        try:
            self._timer.set_ns(self._deadline_ns)
            await waiter
        finally:
            self._waiter = None
            if not waiter.done():  # cancelled: no expiry may wake a later sleeper early
                self._timer.set_ns(0)

    def _attach(self, loop: asyncio.AbstractEventLoop) -> None:
        if self._loop is loop:
            return
        old = self._loop
        if old is not None and not old.is_closed():
            old.remove_reader(self._timer.fd)
        loop.add_reader(self._timer.fd, self._expired)
        self._loop = loop

    def _expired(self) -> None:
        try:
            os.read(self._timer.fd, 8)  # the expiry count; reading re-arms readability
        except BlockingIOError:
            return
        waiter = self._waiter
        # An expiry set for an earlier (cancelled) sleep is ignored: the current deadline decides.
        if waiter is not None and not waiter.done() and self._deadline_reached():
            waiter.set_result(None)

    def _deadline_reached(self) -> bool:
        return time.monotonic_ns() >= self._deadline_ns

    def close(self) -> None:
        """Unregister and close the timerfd (also done when the timer is garbage-collected)."""
        if self._closed:
            return
        self._closed = True
        if self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(self._timer.fd)
        self._loop = None
        self._finalizer()


def open_wake_timer() -> WakeTimer | None:
    """A :class:`WakeTimer`, or None where timerfd is not available (not Linux, no libc symbol)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        timer: _LibcTimerFd | _OsTimerFd = _OsTimerFd() if hasattr(os, "timerfd_create") else _LibcTimerFd()
    except (OSError, AttributeError):
        return None
    return WakeTimer(timer)
