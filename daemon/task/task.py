"""The task seam: what the participant is asked to do, decided inside the tick.

The pipeline owns the arm; a :class:`Task` owns the exercise around it (free teleoperation, one
trial, or a whole study session). The pipeline calls it at three points of every tick, always on
the daemon's clock and with nothing but the tick's own values, so that a replay of the recorded
inputs reproduces every decision of the task too:

- :meth:`Task.execute` for a command whose name is in :attr:`Task.commands` (the experimenter's
  ``next``, ``abort``, ``redo``, the participant's ``gain``), in the command stage, in arrival
  order with the pipeline's own commands;
- :meth:`Task.on_arm` when the arm is accepted (the effector position anchors the targets);
- :meth:`Task.update` after the command was sent, with the measured effector position: it
  validates targets and returns the target to show.

A task acts on the pipeline only through the :class:`TaskControl` it is handed (a mode change, a
re-shaped link, a joystick gain, a controlled stop), never by reaching into it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from common.vocabulary import ControlMode, Status
from daemon.config.models import TaskConfig
from daemon.task.targets import trial_targets
from daemon.task.trial import TargetResult, Trial

EventSink = Callable[[str, str, float], None]
"""``(kind, detail, t_s)``: an event of the task for the recording (``trial``, ``target``, ...)."""


class TaskControl(Protocol):
    """What a task may ask of the pipeline, within the tick it is called in."""

    @property
    def mode(self) -> ControlMode: ...

    @property
    def status(self) -> Status: ...

    def set_mode(self, mode: ControlMode) -> str | None:
        """Switch the control mode (refused, with the reason, when the new mode's inputs are not
        usable while armed)."""
        ...

    def reattach(self) -> None:
        """Re-shape the link from the current body pose and desired point (a new t0)."""
        ...

    def set_joystick_gain_m_s(self, gain_m_s: float) -> None:
        """The joystick gain [m/s at full deflection] from now on."""
        ...

    def stop(self, reason: str) -> None:
        """A controlled stop, latched (the participant re-arms)."""
        ...


@dataclass(frozen=True, slots=True)
class TaskView:
    """What the task sees of one tick, after the command was sent.

    Attributes:
        t_s: daemon time of the tick [s].
        tick: the tick's index.
        status: the safety status at the end of the tick.
        effector_position_in_world: the measured effector position [m], shape (3,).
    """

    t_s: float
    tick: int
    status: Status
    effector_position_in_world: np.ndarray


class Task(Protocol):
    """The exercise around the arm (see the module's docstring)."""

    commands: tuple[str, ...]
    """The command names this task executes (none of the pipeline's own)."""

    buttons: Mapping[str, int]
    """Joystick buttons that issue one of :attr:`commands` when pressed: name -> button index."""

    def describe(self) -> dict[str, Any]:
        """A JSON document from which the same task can be built again at the state it started in
        (a recording keeps it, a replay rebuilds the task from it: ``kind`` names the task)."""
        ...

    @property
    def trial(self) -> Trial | None:
        """The trial under way (or the last one), None when there is none."""
        ...

    @property
    def done(self) -> bool:
        """True once there is nothing left to do (a run on the simulated clock ends then)."""
        ...

    def execute(self, name: str, argument: str | None, now_s: float, control: TaskControl) -> str | None:
        """Execute one of :attr:`commands`; returns the refusal's reason, None when accepted."""
        ...

    def on_arm(self, effector_position_in_world: np.ndarray, now_s: float, control: TaskControl) -> None:
        """The arm was accepted with the effector at this position [m]."""
        ...

    def update(self, view: TaskView, control: TaskControl) -> TargetResult | None:
        """Advance by one tick; returns a target's result in the tick it is validated."""
        ...


class FreeTeleoperation:
    """No task: the participant moves the arm at will (``task.enabled: false``)."""

    commands: tuple[str, ...] = ()
    buttons: Mapping[str, int] = {}
    trial: Trial | None = None
    done = False

    def describe(self) -> dict[str, Any]:
        return {"kind": "free"}

    def execute(self, name: str, argument: str | None, now_s: float, control: TaskControl) -> str | None:
        return f"unknown_command:{name}"

    def on_arm(self, effector_position_in_world: np.ndarray, now_s: float, control: TaskControl) -> None:
        return None

    def update(self, view: TaskView, control: TaskControl) -> TargetResult | None:
        return None


class SingleTrial:
    """The paper's trial, once: its targets are placed around the effector at the first arm.

    Args:
        config: the task's geometry and validation rule.
        emit: where the trial's events go (target shown, target reached, trial done); none if None.
    """

    commands: tuple[str, ...] = ()
    buttons: Mapping[str, int] = {}

    def __init__(self, config: TaskConfig, emit: EventSink | None = None) -> None:
        self.config = config
        self._emit = emit
        self._trial: Trial | None = None
        self._shown: int | None = None

    def describe(self) -> dict[str, Any]:
        return {"kind": "single_trial"}

    @property
    def trial(self) -> Trial | None:
        return self._trial

    @property
    def done(self) -> bool:
        return self._trial is not None and self._trial.done

    def execute(self, name: str, argument: str | None, now_s: float, control: TaskControl) -> str | None:
        return f"unknown_command:{name}"

    def on_arm(self, effector_position_in_world: np.ndarray, now_s: float, control: TaskControl) -> None:
        if self._trial is None:
            config = self.config
            targets = trial_targets(effector_position_in_world, config.sphere_radius_m, config.sphere_targets)
            self._trial = Trial(targets, config.tolerance_m, config.dwell_s)
            self._event("trial", f"start: {len(targets)} targets", now_s)

    def update(self, view: TaskView, control: TaskControl) -> TargetResult | None:
        trial = self._trial
        if trial is None:
            return None
        reached = trial.update(view.t_s, view.effector_position_in_world)
        if reached is not None:
            self._event("target", f"reached {reached.index} in {reached.completion_time_s:.3f} s", view.t_s)
            if trial.done:
                self._event("trial", "done", view.t_s)
        if trial.current_index is not None and trial.current_index != self._shown:
            self._shown = trial.current_index
            self._event("target", f"shown {self._shown}", view.t_s)
        return reached

    def _event(self, kind: str, detail: str, t_s: float) -> None:
        if self._emit is not None:
            self._emit(kind, detail, t_s)
