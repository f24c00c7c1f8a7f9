"""What other threads tell the tick: faults, stops and loop stalls, queued and applied in the decide stage.

A device thread that dies, the watchdog that found no tick, the end of a run or a shutdown may happen at
any moment on any thread; none of them changes the status there. Each is queued here (safe from any
thread: a deque's append is atomic) and the supervisor applies them all at the start of the next tick's
decide stage, in a fixed order, so a recording holds them and a replay can queue them again.
"""

from __future__ import annotations

from collections import deque

from daemon.commands.queue import Report
from daemon.decide.supervisor import SafetySupervisor


class ReportInbox:
    """The reports of other threads, until the next tick applies them."""

    def __init__(self) -> None:
        self._queue: deque[Report] = deque()

    def __len__(self) -> int:
        """Reports waiting for the next tick."""
        return len(self._queue)

    def fault(self, reason: str, immediate: bool) -> None:
        """A fault found outside the tick (a dying background task, a failed display)."""
        self._queue.append(("fault", reason, immediate, 0.0))

    def stop(self, reason: str) -> None:
        """A controlled stop if armed then (the end of a run, a shutdown)."""
        self._queue.append(("stop", reason, False, 0.0))

    def stall(self, stall_s: float) -> None:
        """The loop watchdog found no tick for ``stall_s`` [s]."""
        self._queue.append(("stall", "", False, stall_s))

    def stall_end(self, stall_s: float) -> None:
        """The loop ticks again after a reported stall, which lasted ``stall_s`` [s] in all."""
        self._queue.append(("stall_end", "", False, stall_s))

    def apply(self, supervisor: SafetySupervisor, now_s: float) -> tuple[list[Report], bool]:
        """Hand every queued report to ``supervisor`` at ``now_s`` [s].

        Stalls first, then their ends, then faults and stops, each in arrival order: a stall that ended
        in the tick it was found still counts.

        Returns:
            The reports applied, and whether one was a stall (that tick arms no one: its inputs may
            have been read before the stall ended).
        """
        reports: list[Report] = []
        while self._queue:
            reports.append(self._queue.popleft())
        stalled = False
        for kind, _, _, stall_s in reports:
            if kind == "stall":
                supervisor.loop_stalled(stall_s, now_s)
                stalled = True
        for kind, _, _, stall_s in reports:
            if kind == "stall_end":
                supervisor.stall_ended(stall_s)
        for kind, reason, immediate, _ in reports:
            if kind == "fault":
                supervisor.fault(reason, now_s, immediate)
            elif kind == "stop" and supervisor.status == "armed":
                supervisor.stop(reason, now_s)
        return reports, stalled


class ButtonPresses:
    """New presses of the joystick buttons bound to commands: a held button is one press."""

    def __init__(self) -> None:
        self._before: tuple[bool, ...] = ()

    def new(self, pressed: tuple[bool, ...], bindings: list[tuple[str, int | None]]) -> list[str]:
        """The commands whose button went down since the previous tick, in the order of ``bindings``
        (``(command, button index or None)``)."""
        names = []
        before = self._before
        for name, index in bindings:
            if index is None or index >= len(pressed) or not pressed[index]:
                continue
            if index < len(before) and before[index]:
                continue  # held, not a new press
            names.append(name)
        self._before = pressed
        return names
