"""Fake adapters that hand a replayed tick what the recorded tick read.

A :class:`Cursor` points at the tick being replayed; the body source, joystick and robot read
from it. Values are handed out as recorded: the same sample, the same health text, the same drop
counters; a robot read or send that raised raises again with the same text (the pipeline turns it
into the same ``robot_error:<text>`` fault).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from adapters.base import JointFeedback
from daemon.clock import SimulatedClock
from daemon.replay.tape import SourceReading, TickReads


class RecordedError(RuntimeError):
    """An adapter error as it was recorded (its text is the original exception's)."""


class Cursor:
    """The tick being replayed (set before each step)."""

    def __init__(self) -> None:
        self.reads: TickReads | None = None

    def current(self) -> TickReads:
        if self.reads is None:
            raise RecordedError("no recorded tick is being replayed")
        return self.reads


class ReplaySource:
    """A recorded input source (the body's or the joystick's readings of each tick).

    Args:
        cursor: the tick being replayed.
        slot: ``body``, ``joystick`` or ``gaze``.
    """

    def __init__(self, cursor: Cursor, slot: str) -> None:
        self._cursor = cursor
        self._slot = slot

    def _reading(self) -> SourceReading:
        reads = self._cursor.current()
        if self._slot == "gaze":
            return reads.gaze
        return reads.body if self._slot == "body" else reads.joystick

    def open(self) -> None:
        return None

    def close(self) -> None:
        return None

    def latest(self, now_s: float) -> Any:
        return self._reading().sample

    def health(self, now_s: float) -> str | None:
        return self._reading().health

    @property
    def dropped(self) -> int:
        return self._reading().dropped

    @property
    def last_drop_reason(self) -> str | None:
        return self._reading().last_drop_reason


class ReplayRobot:
    """The recorded arm: its feedback as read, its refusals as raised; commands go nowhere."""

    def __init__(self, cursor: Cursor) -> None:
        self._cursor = cursor

    def open(self) -> None:
        return None

    def close(self) -> None:
        return None

    def read_feedback(self, now_s: float) -> JointFeedback:
        reads = self._cursor.current()
        if reads.feedback is None:
            raise RecordedError(reads.feedback_error or "the recorded read raised")
        return reads.feedback

    def send_joint_velocities(self, velocities_rad_s: np.ndarray, now_s: float) -> None:
        reads = self._cursor.current()
        if reads.send_error is not None:
            raise RecordedError(reads.send_error)

    def stop(self) -> None:
        return None


class ReplayFakeArm:
    """The loopback arm in a replay, stopped when the recorded run stopped its arm.

    A simulated arm stops at the instant ``stop()`` is called, which on the real clock is a little
    after its tick's time: the replay moves its clock to the recorded instant for the call (so the
    arm integrates exactly as the recorded one did). Stops by other threads between two ticks (the
    watchdog's) are made by :meth:`stops_before` before the tick that follows them.

    Args:
        inner: the fake arm (its clock is ``clock``).
        cursor: the tick being replayed.
        clock: the replay's clock.
    """

    def __init__(self, inner: Any, cursor: Cursor, clock: SimulatedClock) -> None:
        self.inner = inner
        self._cursor = cursor
        self._clock = clock
        self._tick_stops: list[float] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def stops_before(self, reads: TickReads) -> None:
        """Make the recorded stops that came before this tick; keep this tick's own for it."""
        self._tick_stops = [called_s for called_s in reads.stops if called_s >= reads.t_s]
        for called_s in reads.stops:
            if called_s < reads.t_s:
                self._clock.advance_to(max(self._clock.now(), called_s))
                self.inner.stop()

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def read_feedback(self, now_s: float) -> JointFeedback:
        feedback: JointFeedback = self.inner.read_feedback(now_s)
        return feedback

    def send_joint_velocities(self, velocities_rad_s: np.ndarray, now_s: float) -> None:
        self.inner.send_joint_velocities(velocities_rad_s, now_s)

    def stop(self) -> None:
        if self._tick_stops:
            self._clock.advance_to(max(self._clock.now(), self._tick_stops.pop(0)))
        self.inner.stop()
