"""The simulated experimenter of a study session on the loopback backend.

It watches the session messages, as the experimenter watches the session's screen, and starts the
next trial ``rest_s`` after a rest began, through the daemon's command queue (origin
``simulated_experimenter``), so the recording holds each of its commands like a person's. A ``next``
the daemon refuses (the last stop still ramping down) is asked again every ``retry_s``.
Deterministic: it acts on daemon time only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from protocol.session import SessionMessage

ORIGIN = "simulated_experimenter"
RETRY_S = 0.5


class SimulatedExperimenter:
    """Starts each trial after a rest.

    Args:
        rest_s: how long the participant rests before the next trial [s].
        submit_command: the daemon's command queue entry (``submit(name, argument, origin)``).
        retry_s: how soon a refused ``next`` is asked again [s].

    Attributes:
        requests: the ``next`` requests submitted so far.
    """

    def __init__(self, rest_s: float, submit_command: Callable[..., Any], retry_s: float = RETRY_S) -> None:
        self.rest_s = rest_s
        self.retry_s = retry_s
        self._submit = submit_command
        self._next_at_s: float | None = None
        self._pending: Any = None
        self._in_rest = False
        self.requests: list[Any] = []

    def observe_session(self, message: SessionMessage) -> None:
        """One session message: a new rest starts the countdown; any other phase cancels it."""
        if message.phase != "rest":
            self._next_at_s, self._in_rest = None, False
        elif not self._in_rest:  # the first message of this rest (the latest is repeated)
            self._in_rest = True
            self._next_at_s = message.t + self.rest_s

    def on_tick(self, now_s: float) -> None:
        """Called once per tick after the step (daemon time ``now_s`` [s])."""
        pending = self._pending
        if pending is not None and pending.reply is not None:
            self._pending = None
            if not pending.reply.accepted and self._in_rest:
                self._next_at_s = now_s + self.retry_s
        if self._next_at_s is None or now_s < self._next_at_s or self._pending is not None:
            return
        self._next_at_s = None
        self._pending = self._submit("next", None, ORIGIN)
        self.requests.append(self._pending)
