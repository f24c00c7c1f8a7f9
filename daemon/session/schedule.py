"""The session's schedule: the trials in order, each with its control mode and its name.

A trial's name is its mode and its rank among the trials of that mode, as in the paper: the
default schedule is Joystick 1, Body 1, Dual 1, Joystick 2, Body 2, Dual 2, Joystick 3. The modes
beyond the paper are named the same way: Mixed 1, Bubble 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from common.vocabulary import MODES
from daemon.config.session import SessionMode

MODE_TITLES: dict[str, str] = {mode: mode.capitalize() for mode in MODES}
"""A trial name's first word per mode: "Joystick", "Body", "Dual", "Mixed", "Bubble"."""


@dataclass(frozen=True, slots=True)
class ScheduledTrial:
    """Attributes:
    index: position in the schedule (0-based).
    mode: the control mode of the trial.
    name: "Body 2": the mode and its rank among the trials of that mode (1-based).
    """

    index: int
    mode: SessionMode
    name: str


def build_schedule(modes: Sequence[SessionMode]) -> tuple[ScheduledTrial, ...]:
    """The trials of a schedule of modes, named in order.

    Raises:
        ValueError: an unknown mode (the message names it and the allowed ones).
    """
    counts: dict[str, int] = {}
    trials = []
    for index, mode in enumerate(modes):
        if mode not in MODE_TITLES:
            raise ValueError(f"schedule[{index}]: {mode!r} is not one of {', '.join(MODE_TITLES)}")
        counts[mode] = counts.get(mode, 0) + 1
        trials.append(ScheduledTrial(index, mode, f"{MODE_TITLES[mode]} {counts[mode]}"))
    return tuple(trials)
