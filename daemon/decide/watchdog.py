"""The independent loop watchdog: a thread that acts when the control loop stops ticking.

A blocked event loop (a hung adapter call, a long GC pause, an accidental blocking call) cannot
stop the arm itself, and the Kinova's velocity commands keep running until replaced. So a thread
outside the event loop watches the loop's heartbeat: the loop calls :meth:`LoopWatchdog.kick`
every tick, and when no kick has come for more than ``timeout_s`` the thread calls ``on_expire``
(the daemon's: a bounded ``robot.stop()``, and the stall reported to the loop, whose safety supervisor
decides what it means: a fault while the arm was armed or stopping, a counted stall while it was still).

The decision is in :meth:`LoopWatchdog.check`, which takes the time explicitly: tests drive it with
a fake clock and no thread. ``on_expire`` runs once per stall; the next kick re-arms it and returns
the stall's whole length (known only then: at the expiry the stall is still going on).

The watchdog reads its own clock (``time.monotonic`` by default), never the loop's: with a
simulated loop clock, time jumps at every tick and would hide a real stall.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

LOGGER = logging.getLogger("bodylink.safety")

THREAD_NAME = "bodylink-watchdog"


class LoopWatchdog:
    """Calls ``on_expire(stall_s)`` from its own thread when the loop misses its heartbeat.

    Args:
        timeout_s: no kick for longer than this is a stall [s].
        on_expire: called with the stall duration [s], once per stall, from the watchdog thread
            (or from the caller of :meth:`check`). Must be bounded: it delays the next check.
        now_s: the watchdog's monotonic clock [s].
        poll_s: how often the thread checks [s]; the reaction time is at most
            ``timeout_s + poll_s`` (plus the scheduler's latency).

    Attributes:
        expirations: stalls detected since construction.
        last_stall_s: the stall duration of the last expiration [s] (None before the first).
    """

    def __init__(
        self,
        timeout_s: float,
        on_expire: Callable[[float], None],
        now_s: Callable[[], float] = time.monotonic,
        poll_s: float = 0.01,
    ) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise ValueError(f"timeout_s must be a finite number > 0, got {timeout_s!r}")
        if not (math.isfinite(poll_s) and poll_s > 0.0):
            raise ValueError(f"poll_s must be a finite number > 0, got {poll_s!r}")
        self.timeout_s = timeout_s
        self.poll_s = poll_s
        self._on_expire = on_expire
        self._now_s = now_s
        self._lock = threading.Lock()
        # The heartbeat reference: the last kick, or arm()/start() before the first kick.
        self._reference_s: float | None = None
        self._expired = False
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None
        self.expirations = 0
        self.last_stall_s: float | None = None

    # -- the loop's side -----------------------------------------------------------------------

    def kick(self) -> float | None:
        """Heartbeat from the control loop, once per tick: re-arms the watchdog after a stall.

        Returns:
            The whole length of the stall this kick ends [s] (from the last kick to this one) if
            the watchdog had reported it; None otherwise.
        """
        now_s = self._now_s()
        with self._lock:
            ended_s = None
            if self._expired and self._reference_s is not None:
                ended_s = now_s - self._reference_s
            self._reference_s = now_s
            self._expired = False
        return ended_s

    # -- the decision (pure, testable with a fake clock) ---------------------------------------

    def arm(self, now: float | None = None) -> None:
        """Start counting from ``now`` [s] (the watchdog's clock if None) as if the loop had kicked.

        :meth:`start` does this, so a loop that never ticks also trips the watchdog. Tests call it
        to exercise :meth:`check` without a thread.
        """
        reference_s = self._now_s() if now is None else now
        with self._lock:
            self._reference_s = reference_s
            self._expired = False

    @property
    def expired(self) -> bool:
        """The loop is in a stall that has already been reported (no kick since)."""
        with self._lock:
            return self._expired

    def check(self, now: float | None = None) -> bool:
        """Report a stall if the loop has not kicked for more than ``timeout_s``.

        Calls ``on_expire(stall_s)`` at the first check that sees a stall, and not again until a
        kick re-arms the watchdog. An exception from ``on_expire`` is logged, never raised.
        Before :meth:`arm`, :meth:`start` or the first :meth:`kick` there is nothing to watch.

        Args:
            now: the time of the check [s] on the watchdog's clock (read from it if None).

        Returns:
            True while the loop is stalled (whether reported now or by an earlier check).
        """
        now_s = self._now_s() if now is None else now
        with self._lock:
            if self._reference_s is None:
                return False
            stall_s = now_s - self._reference_s
            if stall_s <= self.timeout_s:
                return False
            if self._expired:
                return True
            # Decided under the lock (so two concurrent checks cannot both fire), run outside it:
            # a kick from a loop that comes back must not wait for a slow robot stop.
            self._expired = True
            self.expirations += 1
            self.last_stall_s = stall_s
        # A warning: what the stall means (a fault, or nothing to stop) is the loop's to say and log.
        LOGGER.warning(
            "loop watchdog: no control-loop tick for %.3f s (limit %.3f s), stopping the arm",
            stall_s,
            self.timeout_s,
        )
        try:
            self._on_expire(stall_s)
        except Exception:
            LOGGER.exception("loop watchdog: on_expire raised")
        return True

    # -- the thread ----------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        """The watchdog thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """Arm the watchdog (the timeout counts from now) and start its thread.

        Raises:
            RuntimeError: the thread is already running.
        """
        if self.running:
            raise RuntimeError("the loop watchdog is already running")
        self.arm()
        self._stop_event.clear()
        self._thread = threading.Thread(target=self._run, name=THREAD_NAME, daemon=True)
        self._thread.start()

    def stop(self, join_timeout_s: float = 1.0) -> bool:
        """Stop the thread and wait for it at most ``join_timeout_s`` [s]. Idempotent.

        Returns:
            True if the thread has ended (or never ran); False if it is still inside ``on_expire``.
        """
        self._stop_event.set()
        thread = self._thread
        if thread is None:
            return True
        if thread is not threading.current_thread():  # on_expire may stop its own watchdog
            thread.join(join_timeout_s)
        if thread.is_alive():
            LOGGER.warning("loop watchdog: thread still busy %.3f s after stop()", join_timeout_s)
            return False
        self._thread = None
        return True

    def _run(self) -> None:
        while not self._stop_event.wait(self.poll_s):
            try:
                self.check()
            # Whatever goes wrong (a broken clock, a SystemExit from on_expire), the thread must
            # live on: it is the last layer inside the daemon.
            except BaseException:
                LOGGER.exception("loop watchdog: check failed")
