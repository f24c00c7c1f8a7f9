"""The robot tap: a recording robot adapter between the pipeline and the real one.

Everything that crosses the robot seam is kept in order (every feedback read, every command sent,
every ``stop()``), so a test can say "finite, then a ramp, then exactly zero, then stop()". It is
put in place by injection: hand it to ``ControlPipeline(config, model, inputs, tap)``, or give
:func:`tapping` to ``Daemon(config, clock, create_adapter=...)`` so that the daemon builds its robot
slot as the tap (then the pipeline's commands and the daemon's bounded stops both go through it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from adapters import registry
from adapters.base import JointFeedback, RobotAdapter
from common.arrays import FloatArray

CreateAdapter = Callable[[str, Any, registry.AdapterContext], Any]


@dataclass(frozen=True, slots=True)
class RobotEvent:
    """One call across the robot seam: ``send`` (with its command) or ``stop``.

    Attributes:
        kind: ``send`` or ``stop``.
        t_s: daemon time of the call [s] (of the command's tick for ``send``).
        command_rad_s: the joint velocities sent [rad/s] (None for ``stop``).
    """

    kind: str
    t_s: float
    command_rad_s: FloatArray | None = None


class CommandLog(list[FloatArray]):
    """The commands sent, in order, one per tick [rad/s]: a list (``log[k]`` is tick k's command);
    called with a window of daemon time, the commands sent in it as one array (a row per tick)."""

    def __init__(self) -> None:
        super().__init__()
        self.times_s: list[float] = []

    def add(self, t_s: float, command_rad_s: FloatArray) -> None:
        self.times_s.append(t_s)
        self.append(command_rad_s)

    def __call__(self, from_s: float = -math.inf, until_s: float = math.inf) -> FloatArray:
        """The commands sent in [from_s, until_s] [s], one row per tick [rad/s]."""
        rows = [c for t_s, c in zip(self.times_s, self, strict=True) if from_s <= t_s <= until_s]
        return np.array(rows, dtype=np.float64).reshape(len(rows), -1)


class RobotTap:
    """A robot adapter that forwards every call to ``inner`` and records it.

    Args:
        inner: the adapter behind the tap.
        now_s: the daemon clock, for the time of each ``stop()`` [s] (without it, a stop is
            stamped with the last command's time).

    Attributes:
        events: every send and stop, in order.
        feedback: every feedback reading handed to the pipeline, in order.
        commands: every command sent (see :class:`CommandLog`).
    """

    def __init__(self, inner: RobotAdapter, now_s: Callable[[], float] | None = None) -> None:
        self.inner = inner
        self._now_s = now_s
        self.events: list[RobotEvent] = []
        self.feedback: list[JointFeedback] = []
        self.commands = CommandLog()

    @property
    def robot(self) -> RobotAdapter:
        """The adapter behind the tap (``inner``)."""
        return self.inner

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def read_feedback(self, now_s: float) -> JointFeedback:
        feedback = self.inner.read_feedback(now_s)
        self.feedback.append(feedback)
        return feedback

    def send_joint_velocities(self, velocities_rad_s: FloatArray, now_s: float) -> None:
        command = np.array(velocities_rad_s, dtype=np.float64)
        self.events.append(RobotEvent("send", now_s, command))
        self.commands.add(now_s, command)
        self.inner.send_joint_velocities(velocities_rad_s, now_s)

    def stop(self) -> None:
        if self._now_s is not None:
            t_s = self._now_s()
        else:
            t_s = self.commands.times_s[-1] if self.commands.times_s else math.nan
        self.events.append(RobotEvent("stop", t_s))
        self.inner.stop()

    def forget(self) -> None:
        """Drop what was recorded so far (a run's record that starts after the daemon's build)."""
        self.events.clear()
        self.feedback.clear()
        self.commands = CommandLog()

    # -- reading what crossed ---------------------------------------------------------------------

    @property
    def sent(self) -> list[tuple[float, FloatArray]]:
        """(daemon time [s], joint velocities [rad/s]) of every command, in order."""
        return list(zip(self.commands.times_s, self.commands, strict=True))

    def sends(self, from_s: float = -math.inf, until_s: float = math.inf) -> list[RobotEvent]:
        return [e for e in self.events if e.kind == "send" and from_s <= e.t_s <= until_s]

    def stop_times(self) -> list[float]:
        return [e.t_s for e in self.events if e.kind == "stop"]

    @property
    def stops_after_command(self) -> list[int]:
        """For every ``stop()``, how many commands had been sent before it."""
        counts, sends = [], 0
        for event in self.events:
            if event.kind == "send":
                sends += 1
            else:
                counts.append(sends)
        return counts

    def all_finite(self) -> bool:
        return all(bool(np.all(np.isfinite(command))) for command in self.commands)


def tapping(taps: list[RobotTap], create_adapter: CreateAdapter = registry.create) -> CreateAdapter:
    """A ``create_adapter`` for :class:`daemon.runtime.Daemon` that builds the robot slot as a
    :class:`RobotTap` (on the daemon clock) around what ``create_adapter`` builds, and appends
    it to ``taps``; the other slots are built unchanged."""

    def create(slot: str, slot_config: Any, context: registry.AdapterContext) -> Any:
        adapter = create_adapter(slot, slot_config, context)
        if slot != "robot":
            return adapter
        tap = RobotTap(adapter, context.now_s)
        taps.append(tap)
        return tap

    return create
