"""Injected clocks: the real monotonic clock and a simulated one for tests, CI and replay.

The control loop never calls ``time`` directly: it asks its :class:`Clock`. With
:class:`SimulatedClock` a run goes as fast as the CPU allows and is fully deterministic; with
:class:`MonotonicClock` it follows ``time.monotonic`` (immune to wall-clock jumps: NTP, suspend).
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol

from daemon.wake_timer import WakeTimer, open_wake_timer


class Clock(Protocol):
    """Time source of the daemon, in seconds on a monotonic time line.

    ``realtime`` says whether the time line is the machine's own: only then do real-time guards
    (the loop watchdog thread, systemd's watchdog) have a meaning.
    """

    realtime: bool

    def now(self) -> float:
        """Current time [s]."""
        ...

    async def sleep_until(self, deadline_s: float) -> None:
        """Return at (or as soon as possible after) ``deadline_s`` [s]."""
        ...


class MonotonicClock:
    """``time.monotonic`` with a precise ``sleep_until``.

    Event-loop timers are only good to about a millisecond (the selector rounds its timeout up to
    whole milliseconds), so on Linux the clock sleeps on a timerfd read by the event loop
    (:mod:`daemon.wake_timer`): the loop wakes at the deadline, to the kernel's timer, without
    spinning, and other tasks run while it sleeps. ``spin_s`` is how long before the deadline the
    sleep ends, the rest spun on the monotonic clock: it hides the wake-up's own latency (the
    event loop's turn, the scheduler) at the price of that much CPU per tick. Where timerfd is not
    available (or ``precise_wake`` is false) the sleep is the event loop's timer, and ``spin_s``
    must cover its millisecond rounding.

    Args:
        spin_s: how long before a deadline to stop sleeping and spin [s].
        precise_wake: use the timerfd where available.
    """

    def __init__(self, spin_s: float = 0.0001, precise_wake: bool = True) -> None:
        if spin_s < 0.0:
            raise ValueError("spin_s must be >= 0")
        self.spin_s = spin_s
        self.realtime = True
        self._timer: WakeTimer | None = open_wake_timer() if precise_wake else None

    @property
    def wake(self) -> str:
        """How the clock sleeps: ``timerfd`` or ``asyncio`` (the event loop's timer)."""
        return "asyncio" if self._timer is None else self._timer.name

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, deadline_s: float) -> None:
        # A deadline already gone returns at once, without yielding: a late tick starts now.
        wake_s = deadline_s - self.spin_s
        if wake_s > time.monotonic():
            timer = self._timer
            if timer is not None and not timer.busy:
                await timer.sleep_until(wake_s)
            else:  # no timerfd here, or a second sleeper on this clock: the event loop's timer
                await asyncio.sleep(wake_s - time.monotonic())
        # Spin without yielding: the last fraction of a tick is below the wake-up's precision.
        while time.monotonic() < deadline_s:
            pass


class SimulatedClock:
    """A clock that jumps to each deadline at once: runs are as fast as possible and repeatable.

    Args:
        start_s: the initial time [s].
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._now_s = start_s
        self.realtime = False

    def now(self) -> float:
        return self._now_s

    def advance(self, duration_s: float) -> None:
        """Move time forward by ``duration_s`` [s] (tests use this to model a slow step)."""
        if duration_s < 0.0:
            raise ValueError("a monotonic clock cannot go back")
        self._now_s += duration_s

    def advance_to(self, t_s: float) -> None:
        """Move time to exactly ``t_s`` [s] (a replay sets each recorded tick's time)."""
        if t_s < self._now_s:
            raise ValueError("a monotonic clock cannot go back")
        self._now_s = t_s

    async def sleep_until(self, deadline_s: float) -> None:
        if deadline_s > self._now_s:
            self._now_s = deadline_s
        # Yield once so that other tasks (signal handlers, publishers) still get to run.
        await asyncio.sleep(0)
