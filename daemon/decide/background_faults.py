"""Deaths of background work (device threads, asyncio tasks) collected for the control loop.

A device thread that dies on an unexpected exception leaves its latest value to go stale, and an
asyncio task that dies leaves its exception unread until garbage collection: both are silent
unless someone listens. :class:`BackgroundFaults` listens (``threading.excepthook``, task
done-callbacks, explicit :meth:`BackgroundFaults.record`), logs the traceback at once, and keeps
the entry until the control loop :meth:`~BackgroundFaults.take` s it (once per tick) and turns it
into the fault ``background_task_died:<name>`` and a controlled stop.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import traceback
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from common.reasons import StopReason, with_detail

LOGGER = logging.getLogger("bodylink.safety")

MAX_PENDING = 64  # entries kept between two take() calls: a thread dying in a loop cannot grow memory


@dataclass(frozen=True)
class BackgroundFault:
    """One death of background work.

    Attributes:
        name: the thread's or task's name.
        summary: ``"<ExceptionType>: <message>"``.
        traceback: the formatted traceback (as logged).
    """

    name: str
    summary: str
    traceback: str

    @property
    def fault(self) -> str:
        """The fault code the control loop raises for it."""
        return with_detail(StopReason.BACKGROUND_TASK_DIED, self.name)


class BackgroundFaults:
    """Thread-safe collector of background deaths, polled by the control loop.

    Attributes:
        total: entries recorded since construction (the dropped ones included).
        dropped: entries not kept because ``MAX_PENDING`` were waiting already.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: list[BackgroundFault] = []
        self._previous_hook: Any = None
        self._hook_installed = False
        self.total = 0
        self.dropped = 0

    # -- sources -------------------------------------------------------------------------------

    def record(self, name: str, error: BaseException) -> BackgroundFault:
        """Record that ``name`` died of ``error``; log its traceback at ERROR. Any thread."""
        text = "".join(traceback.format_exception(type(error), error, error.__traceback__))
        return self._add(name, _summary(type(error), error), text)

    def install_thread_hook(self) -> None:
        """Put :meth:`_thread_hook` in front of ``threading.excepthook``. Idempotent."""
        with self._lock:
            if self._hook_installed:
                return
            self._previous_hook = threading.excepthook
            threading.excepthook = self._thread_hook
            self._hook_installed = True

    def uninstall(self) -> None:
        """Give ``threading.excepthook`` back as it was before :meth:`install_thread_hook`."""
        with self._lock:
            if not self._hook_installed:
                return
            self._hook_installed = False
            if threading.excepthook == self._thread_hook:
                threading.excepthook = self._previous_hook
            else:
                # Someone chained a hook on top of ours: leave theirs, ours now only passes through.
                LOGGER.warning("threading.excepthook was replaced after ours; left in place")

    def watch(self, task: asyncio.Task[Any], name: str | None = None) -> None:
        """Record ``task`` if it ends with an exception (a cancelled task is not a death).

        Args:
            task: the task to watch.
            name: the name in the fault (the task's own name if None).
        """
        task_name = name if name is not None else task.get_name()

        def done(finished: asyncio.Task[Any]) -> None:
            if finished.cancelled():
                return
            # Reading the exception also marks it retrieved: asyncio's "never retrieved" message
            # would only repeat what record() logs.
            error = finished.exception()
            if error is not None:
                self.record(task_name, error)

        task.add_done_callback(done)

    # -- the loop's side -----------------------------------------------------------------------

    def take(self) -> list[BackgroundFault]:
        """Return the entries recorded since the last call, and forget them. Any thread."""
        with self._lock:
            taken, self._pending = self._pending, []
        return taken

    def __enter__(self) -> BackgroundFaults:
        self.install_thread_hook()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.uninstall()

    # -- internals -----------------------------------------------------------------------------

    def _thread_hook(self, args: threading.ExceptHookArgs) -> None:
        with self._lock:
            active = self._hook_installed
            previous = self._previous_hook
        if active:
            name = args.thread.name if args.thread is not None else "<unknown thread>"
            text = "".join(traceback.format_exception(args.exc_type, args.exc_value, args.exc_traceback))
            self._add(name, _summary(args.exc_type, args.exc_value), text)
        # Chain to an earlier custom hook; Python's default one would only print the same
        # traceback to stderr again (we logged it), so it is skipped while we are active.
        if previous is not None and (not active or previous is not threading.__excepthook__):
            previous(args)

    def _add(self, name: str, summary: str, text: str) -> BackgroundFault:
        entry = BackgroundFault(name=name, summary=summary, traceback=text)
        with self._lock:
            self.total += 1
            kept = len(self._pending) < MAX_PENDING
            if kept:
                self._pending.append(entry)
            else:
                self.dropped += 1
        LOGGER.error("background work %r died: %s\n%s", name, summary, text.rstrip())
        return entry


def _summary(exc_type: type[BaseException], error: BaseException | None) -> str:
    return f"{exc_type.__name__}: {error}" if error is not None and str(error) else exc_type.__name__
