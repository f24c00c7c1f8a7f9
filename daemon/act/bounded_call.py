"""Best-effort calls with a bound on the caller's wait: a hung robot ``Stop()`` must not hang the daemon.

``call_with_timeout`` runs the function in a fresh daemon thread and waits at most ``timeout_s``.
A call that does not answer in time is abandoned, not killed (Python cannot kill a thread): it may
still finish later, and then says so in the log. A daemon thread never holds up the interpreter's
exit, so an abandoned call cannot keep a stopped daemon alive either.

Used on the fault paths (the loop watchdog's stop, a robot error, shutdown), where the stop is
best effort and the robot's own inactivity timeout is the layer below.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

LOGGER = logging.getLogger("bodylink.safety")


@dataclass(frozen=True)
class CallOutcome:
    """What became of one bounded call.

    Attributes:
        name: the name given to the call (for logs and status).
        finished: the function returned or raised within the timeout.
        error: what it raised (None if it returned, or did not finish in time).
        elapsed_s: how long the caller waited [s].
    """

    name: str
    finished: bool
    error: BaseException | None
    elapsed_s: float

    @property
    def ok(self) -> bool:
        """The function returned within the timeout, without an exception."""
        return self.finished and self.error is None

    def describe(self) -> str:
        """One line for a log or a status field."""
        if not self.finished:
            return f"{self.name}: no answer within {self.elapsed_s:.3f} s"
        if self.error is not None:
            return f"{self.name}: {type(self.error).__name__}: {self.error}"
        return f"{self.name}: done in {self.elapsed_s:.3f} s"


class _Call:
    """State shared between the caller and the worker thread of one call."""

    def __init__(self, fn: Callable[[], object], name: str, started_s: float) -> None:
        self.fn = fn
        self.name = name
        self.started_s = started_s
        self.done = threading.Event()
        self.error: BaseException | None = None
        self.lock = threading.Lock()
        self.abandoned = False

    def run(self) -> None:
        try:
            self.fn()
        # BaseException too: a SystemExit or KeyboardInterrupt raised inside a robot call must not
        # pass for a successful stop.
        except BaseException as error:
            self.error = error
            LOGGER.error("bounded call %s raised", self.name, exc_info=error)
        finally:
            with self.lock:
                abandoned = self.abandoned
                self.done.set()
            if abandoned:
                # The caller gave up on it: the log is the only place where its end shows.
                LOGGER.warning(
                    "bounded call %s finished %.3f s after its start, after the caller had given up",
                    self.name,
                    time.monotonic() - self.started_s,
                )


def call_with_timeout(fn: Callable[[], object], timeout_s: float, name: str) -> CallOutcome:
    """Run ``fn()`` in a fresh daemon thread and wait for it at most ``timeout_s``.

    An exception from ``fn`` is caught, logged with its traceback (logger ``bodylink.safety``) and
    returned in the outcome; it never propagates to the caller.

    Args:
        fn: the call, without arguments (bind them with a lambda or ``functools.partial``).
        timeout_s: the longest wait [s], > 0.
        name: what the call is, for the thread name and the logs (e.g. ``"robot.stop"``).

    Returns:
        The outcome: finished or not, the error, the time waited [s].

    Raises:
        ValueError: ``timeout_s`` is not a finite positive number.
    """
    if not (math.isfinite(timeout_s) and timeout_s > 0.0):
        raise ValueError(f"timeout_s must be a finite number > 0, got {timeout_s!r}")
    started_s = time.monotonic()
    call = _Call(fn, name, started_s)
    try:
        threading.Thread(target=call.run, name=f"bodylink-call-{name}", daemon=True).start()
    except RuntimeError:
        # No new threads at interpreter shutdown (or the thread limit is reached): a stop that may
        # block is still better than no stop at all.
        LOGGER.warning("bounded call %s: no thread could be started, calling it inline", name)
        call.run()
    finished = call.done.wait(timeout_s)
    elapsed_s = time.monotonic() - started_s
    if not finished:
        with call.lock:
            # Re-check under the lock: the call may have ended between the wait and here.
            finished = call.done.is_set()
            call.abandoned = not finished
    if not finished:
        LOGGER.error("bounded call %s: no answer within %.3f s, abandoned", name, timeout_s)
    error = call.error if finished else None
    return CallOutcome(name=name, finished=finished, error=error, elapsed_s=elapsed_s)
