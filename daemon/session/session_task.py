"""The study session as a :class:`daemon.task.task.Task`: the paper's protocol, decided inside the tick.

Phases: familiarisation -> rest -> trial -> rest -> ... -> done.

- **familiarisation** (first tick, unless the gain was kept already): joystick mode, the configured
  default gain, no targets. ``gain`` (argument ``next`` or none: the next gain of the list; or one of
  the listed values) switches the gain; ``keep`` keeps it for the whole session, ends the
  familiarisation with a controlled stop and goes to rest.
- **rest**: the arm may be still or moved freely; ``next`` starts the first trial not complete,
  ``redo`` the last one completed (a new attempt, both kept in the manifest). A trial redone stays
  complete whatever its redo's end: an aborted (or interrupted) redo is kept as such in the
  manifest, and ``next`` goes on with the schedule.
- **trial**: at its start the trial's mode is set; its targets appear at the participant's arm
  (the link is shaped there, by the arm's anchor, and stays fixed) or at once, with a re-shaped link,
  when the participant is armed already. The targets are centred per ``session.sphere_center``. With
  ``session.target_time_limit_s``, a target not validated within it is missed (``target: missed K
  after X s``) and the next one appears (:meth:`daemon.task.trial.Trial.miss`). The
  trial's end is a controlled stop (``trial_done``), then rest. ``abort`` stops (``trial_aborted``):
  the trial is to run again (unless it was a redo, see rest).
- **done**: every trial complete (:attr:`SessionTask.done`: the daemon run ends). The session is
  done as soon as the trial that completes it ends, with no rest after it: that trial cannot be
  redone. This is intended: once every trial is complete the session is over; ``redo`` repeats a
  trial in the rest that follows it, while the session goes on.

Everything is decided from the tick's own values (its time, its commands, the :class:`TaskView`):
a replay of the same inputs takes the same decisions. The manifest (a side effect only) and the
events and session messages go to the sinks the task is given.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, Literal

import numpy as np
from pydantic import ValidationError

from common.reasons import StopReason
from daemon.config.models import Config
from daemon.session.manifest import Attempt, Manifest, ManifestError, TrialEntry
from daemon.task.targets import trial_targets
from daemon.task.task import EventSink, TaskControl, TaskView
from daemon.task.trial import TargetResult, Trial
from protocol.keys import SESSION_COMMANDS
from protocol.session import SessionMessage

SessionPublish = Callable[[SessionMessage, float], None]
"""``(message, t_s)``: a session message for the headset (Zenoh) and the recording."""
ManifestSink = Callable[[Manifest], None]
"""Receives a copy of the manifest after every change (a :class:`ManifestWriter`'s ``submit``)."""
Phase = Literal["starting", "familiarisation", "rest", "trial", "done"]
DESCRIPTION_KIND = "session"
DESCRIPTION_VERSION = 1


class SessionTask:
    """A study session (see the module's docstring).

    Args:
        manifest: the session as it stands when this daemon run starts (a resumed session's trials
            marked ``interrupted`` already); the task keeps its own copy.
        config: the effective configuration (``session`` and ``task`` sections).
        run_file: the name of this run's recording, for the manifest's attempts.
        emit: the recording's events; none if None.
        publish: the session messages; none if None.
        manifest_sink: where the manifest goes after every change; none if None (a replay).
    """

    commands: tuple[str, ...] = SESSION_COMMANDS

    def __init__(
        self,
        manifest: Manifest,
        config: Config,
        run_file: str,
        emit: EventSink | None = None,
        publish: SessionPublish | None = None,
        manifest_sink: ManifestSink | None = None,
    ) -> None:
        self.config = config
        self.run_file = run_file
        self._start = manifest.model_copy(deep=True)
        self.manifest = manifest.model_copy(deep=True)
        self._emit = emit
        self._publish = publish
        self._manifest_sink = manifest_sink
        buttons = config.session.buttons
        self.buttons: Mapping[str, int] = {
            name: index
            for name, index in (("gain", buttons.gain), ("keep", buttons.keep), ("next", buttons.next))
            if index is not None
        }
        gains = self.manifest.gains_m_s
        kept = self.manifest.gain_m_s
        self._gain_index = (
            _closest(gains, kept)
            if kept is not None
            else min(config.session.default_gain_index, len(gains) - 1)
        )
        self._phase: Phase = "starting"
        self._trial_index: int | None = None
        self._trial: Trial | None = None
        self._shown: int | None = None
        self._last_effector: np.ndarray | None = None
        self.last_message: SessionMessage | None = None

    # The Task protocol ------------------------------------------------------------------------
    def describe(self) -> dict[str, Any]:
        """The session at the start of this run: the manifest then, and the run's file name."""
        return {
            "kind": DESCRIPTION_KIND,
            "version": DESCRIPTION_VERSION,
            "run_file": self.run_file,
            "manifest": self._start.model_dump(mode="json"),
        }

    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def trial(self) -> Trial | None:
        """The trial under way (its targets shown), None outside a trial."""
        return self._trial if self._phase == "trial" else None

    @property
    def done(self) -> bool:
        return self._phase == "done"

    @property
    def gain_m_s(self) -> float:
        return self.manifest.gains_m_s[self._gain_index]

    def execute(self, name: str, argument: str | None, now_s: float, control: TaskControl) -> str | None:
        if self._phase == "starting":
            return "session_not_started"
        if name == "gain":
            return self._switch_gain(argument, now_s, control)
        if name == "keep":
            return self._keep(now_s, control)
        if name == "next":
            return self._next(now_s, control)
        if name == "abort":
            return self._abort(now_s, control)
        if name == "redo":
            return self._redo(now_s, control)
        return f"unknown_command:{name}"

    def on_arm(self, effector_position_in_world: np.ndarray, now_s: float, control: TaskControl) -> None:
        if self._phase == "trial" and self._trial is None:
            self._place_targets(effector_position_in_world, now_s)

    def update(self, view: TaskView, control: TaskControl) -> TargetResult | None:
        if np.all(np.isfinite(view.effector_position_in_world)):
            self._last_effector = view.effector_position_in_world.copy()
        if self._phase == "starting":
            self._begin(view.t_s, control)
            return None
        trial = self._trial
        if self._phase != "trial" or trial is None:
            return None
        reached = trial.update(view.t_s, view.effector_position_in_world)
        entry = self._entry()
        limit_s = self.config.session.target_time_limit_s
        if reached is None and trial.overdue(view.t_s, limit_s):
            missed = trial.miss(view.t_s)
            entry.attempts[-1].targets_missed += 1
            self._event("target", f"missed {missed.index} after {limit_s:.3f} s ({entry.name})", view.t_s)
            if trial.done:
                self._finish_trial(view.t_s, control)
                return None
            self._changed()
        elif reached is not None:
            entry.attempts[-1].targets_reached += 1
            self._event(
                "target",
                f"validated {reached.index} in {reached.completion_time_s:.3f} s ({entry.name})",
                view.t_s,
            )
            if trial.done:
                self._finish_trial(view.t_s, control)
                return reached
            self._changed()
        if trial.current_index is not None and trial.current_index != self._shown:
            self._shown = trial.current_index
            self._event("target", f"shown {self._shown} ({entry.name})", view.t_s)
            self._publish_message(view.t_s)
        return reached

    # Phases -----------------------------------------------------------------------------------
    def _begin(self, now_s: float, control: TaskControl) -> None:
        manifest = self.manifest
        complete = sum(trial.status == "complete" for trial in manifest.trials)
        verb = "resume" if len(manifest.runs) > 1 else "start"  # runs: this one included
        self._event(
            "session",
            f"{verb}: participant {manifest.participant}, {len(manifest.trials)} trials, "
            f"{complete} complete, recording {self.run_file}",
            now_s,
        )
        control.set_joystick_gain_m_s(self.gain_m_s)
        if manifest.done:
            self._phase = "done"
            self._event("session", "end: every trial complete", now_s)
        elif manifest.gain_m_s is None:
            self._phase = "familiarisation"
            control.set_mode("joystick")
            familiarisation = manifest.familiarisation
            familiarisation.status = "running"
            familiarisation.file, familiarisation.start_s, familiarisation.end_s = self.run_file, now_s, None
            familiarisation.gains_tried_m_s = [self.gain_m_s]
            self._event("familiarisation", f"start: gain {self.gain_m_s:g} m/s", now_s)
        else:
            self._phase = "rest"
            self._event("gain", f"session gain {self.gain_m_s:g} m/s (kept)", now_s)
        self._changed(now_s)

    def _switch_gain(self, argument: str | None, now_s: float, control: TaskControl) -> str | None:
        if self._phase != "familiarisation":
            return "not_in_familiarisation"
        gains = self.manifest.gains_m_s
        if argument is None or argument == "next":
            index = (self._gain_index + 1) % len(gains)
        else:
            named = _gain_index(gains, argument)
            if named is None:
                listed = ", ".join(f"{gain:g}" for gain in gains)
                return f"bad_gain:{argument[:16]} (allowed: next, {listed})"
            index = named
        self._gain_index = index
        control.set_joystick_gain_m_s(self.gain_m_s)
        self.manifest.familiarisation.gains_tried_m_s.append(self.gain_m_s)
        self._event("gain", f"{self.gain_m_s:g} m/s (familiarisation)", now_s)
        self._changed(now_s)
        return None

    def _keep(self, now_s: float, control: TaskControl) -> str | None:
        if self._phase != "familiarisation":
            return "not_in_familiarisation"
        manifest = self.manifest
        manifest.gain_m_s = self.gain_m_s
        manifest.familiarisation.status = "complete"
        manifest.familiarisation.end_s = now_s
        control.stop(StopReason.FAMILIARISATION_DONE)
        self._phase = "rest"
        self._event("gain", f"kept {self.gain_m_s:g} m/s", now_s)
        self._event("familiarisation", f"end: gain {self.gain_m_s:g} m/s kept", now_s)
        self._changed(now_s)
        return None

    def _next(self, now_s: float, control: TaskControl) -> str | None:
        refusal = self._refusal_outside_rest(control)
        if refusal is not None:
            return refusal
        index = self.manifest.next_trial()
        if index is None:  # unreachable: rest with nothing to do is done
            return "session_done"
        return self._start_trial(index, now_s, control, redo=False)

    def _redo(self, now_s: float, control: TaskControl) -> str | None:
        refusal = self._refusal_outside_rest(control)
        if refusal is not None:
            return refusal
        index = self.manifest.last_finished
        if index is None:
            return "nothing_to_redo"
        return self._start_trial(index, now_s, control, redo=True)

    def _refusal_outside_rest(self, control: TaskControl) -> str | None:
        if self._phase == "familiarisation":
            return "familiarisation_not_kept"
        if self._phase == "trial":
            return "trial_running"
        if self._phase == "done":
            return "session_done"
        if control.status == "stopping":
            return "stopping"  # the last stop's ramp first: a mode change waits for a still arm
        return None

    def _start_trial(self, index: int, now_s: float, control: TaskControl, redo: bool) -> str | None:
        entry = self.manifest.trials[index]
        refusal = control.set_mode(entry.mode)
        if refusal is not None:
            return refusal
        entry.status = "running"
        entry.attempts.append(Attempt(status="running", file=self.run_file, start_s=now_s, redo=redo))
        self._phase, self._trial_index, self._trial, self._shown = "trial", index, None, None
        self._event(
            "trial",
            f"start {index} {entry.name} ({entry.mode}), trial {index + 1}/{len(self.manifest.trials)}, "
            f"attempt {len(entry.attempts)}{', redo' if redo else ''}",
            now_s,
        )
        if control.status == "armed" and self._last_effector is not None:
            control.reattach()  # the link is shaped now, as at an arm
            self._place_targets(self._last_effector, now_s)
        self._changed(now_s)
        return None

    def _place_targets(self, effector_position_in_world: np.ndarray, now_s: float) -> None:
        manifest, task = self.manifest, self.config.task
        if self.config.session.sphere_center == "each_trial_arm" or manifest.sphere_center_in_world_m is None:
            position = effector_position_in_world
            manifest.sphere_center_in_world_m = (float(position[0]), float(position[1]), float(position[2]))
        center = np.array(manifest.sphere_center_in_world_m)
        targets = trial_targets(center, task.sphere_radius_m, task.sphere_targets)
        self._trial = Trial(targets, task.tolerance_m, task.dwell_s)
        self._shown = None
        x, y, z = manifest.sphere_center_in_world_m
        self._event(
            "trial",
            f"targets {len(targets)} around ({x:.4f}, {y:.4f}, {z:.4f}) m ({self._entry().name})",
            now_s,
        )
        self._changed(now_s)

    def _finish_trial(self, now_s: float, control: TaskControl) -> None:
        entry = self._entry()
        attempt = entry.attempts[-1]
        entry.end_attempt("complete", now_s)
        self.manifest.last_finished = entry.index
        control.stop(StopReason.TRIAL_DONE)
        missed = f", {attempt.targets_missed} missed" if attempt.targets_missed else ""
        self._event(
            "trial",
            f"end {entry.index} {entry.name}: {attempt.targets_reached} targets{missed}, complete",
            now_s,
        )
        self._phase, self._trial_index = ("done" if self.manifest.done else "rest"), None
        if self._phase == "done":
            self._event("session", f"end: {len(self.manifest.trials)} trials complete", now_s)
        self._changed(now_s)

    def _abort(self, now_s: float, control: TaskControl) -> str | None:
        if self._phase != "trial":
            return "no_trial_running"
        entry = self._entry()
        attempt = entry.attempts[-1]
        entry.end_attempt("aborted", now_s)
        control.stop(StopReason.TRIAL_ABORTED)
        kept = ", the trial stays complete (a redo)" if entry.status == "complete" else ""
        self._event(
            "trial", f"abort {entry.index} {entry.name} after {attempt.targets_reached} targets{kept}", now_s
        )
        self._phase, self._trial_index = "rest", None
        self._changed(now_s)
        return None

    def end_run(self, now_s: float) -> None:
        """This daemon run ended (a signal) with a trial or the familiarisation under way: it is
        ``interrupted`` (run again from its start at the resume; a redo's trial stays complete).
        Called after the loop."""
        manifest = self.manifest
        if self._phase == "trial":
            entry = self._entry()
            entry.end_attempt("interrupted", now_s)
            kept = ", the trial stays complete (a redo)" if entry.status == "complete" else ""
            self._event("trial", f"interrupted {entry.index} {entry.name}: the run ended{kept}", now_s)
        elif self._phase == "familiarisation":
            manifest.familiarisation.status, manifest.familiarisation.end_s = "interrupted", now_s
            self._event("familiarisation", "interrupted: the run ended", now_s)
        else:
            return
        self._phase = "rest"
        self._changed(now_s)

    # Outputs ----------------------------------------------------------------------------------
    def _entry(self) -> TrialEntry:
        assert self._trial_index is not None
        return self.manifest.trials[self._trial_index]

    def _changed(self, now_s: float | None = None) -> None:
        if self._manifest_sink is not None:
            self._manifest_sink(self.manifest.model_copy(deep=True))
        if now_s is not None:
            self._publish_message(now_s)

    def _event(self, kind: str, detail: str, t_s: float) -> None:
        if self._emit is not None:
            self._emit(kind, detail, t_s)

    def _publish_message(self, t_s: float) -> None:
        message = self.message(t_s)
        self.last_message = message
        if self._publish is not None:
            self._publish(message, t_s)

    def message(self, t_s: float) -> SessionMessage:
        """The session message for the present state, stamped ``t_s``."""
        manifest = self.manifest
        phase = "familiarisation" if self._phase == "starting" else self._phase
        index = self._trial_index if self._phase == "trial" else manifest.next_trial()
        entry = None if index is None else manifest.trials[index]
        trial = self.trial
        target = None if trial is None else trial.current_target
        prompt = {
            "familiarisation": "Practice: choose your joystick gain, then keep it",
            "rest": f"Rest. Next: {entry.name}" if entry is not None else "Rest",
            "trial": f"{entry.name}: " + ("reach the target" if target is not None else "arm to start")
            if entry is not None
            else "",
            "done": "Session complete. Thank you!",
        }[phase]
        return SessionMessage(
            t=t_s,
            participant=manifest.participant,
            phase=phase,
            trial_index=index,
            trial_name=None if entry is None else entry.name,
            trial_mode=None if entry is None else entry.mode,
            trial_count=len(manifest.trials),
            trials_complete=sum(t.status == "complete" for t in manifest.trials),
            attempt=len(entry.attempts) if entry is not None and self._phase == "trial" else None,
            target_index=None if trial is None else trial.current_index,
            target_count=None if trial is None else len(trial.targets_in_world),
            target_position_in_world=None
            if target is None
            else (float(target[0]), float(target[1]), float(target[2])),
            target_radius_m=None if target is None or trial is None else trial.tolerance_m,
            gain_m_s=self.gain_m_s,
            gains_m_s=tuple(manifest.gains_m_s),
            gain_kept=manifest.gain_m_s is not None,
            prompt=prompt,
        )


def _closest(gains: list[float], gain: float) -> int:
    return min(range(len(gains)), key=lambda index: abs(gains[index] - gain))


def _gain_index(gains: list[float], argument: str) -> int | None:
    """The index of the listed gain ``argument`` names (within 1e-9 m/s), None if none."""
    try:
        value = float(argument)
    except ValueError:
        return None
    if not math.isfinite(value):
        return None
    matches = [index for index, gain in enumerate(gains) if abs(gain - value) <= 1e-9]
    return matches[0] if matches else None


def session_task_from_description(
    description: dict[str, Any],
    config: Config,
    emit: EventSink | None,
    publish: SessionPublish | None,
) -> SessionTask:
    """The session task exactly as it started the recorded run (for a replay): no manifest written.

    Args:
        description: what :meth:`SessionTask.describe` returned (kept in the recording).
        config: the recording's configuration.

    Raises:
        ValueError: the description is not a session's, or its manifest is invalid (the message
            names the key).
    """
    if description.get("kind") != DESCRIPTION_KIND:
        raise ValueError(f"task description: kind {description.get('kind')!r} is not {DESCRIPTION_KIND!r}")
    if description.get("version") != DESCRIPTION_VERSION:
        raise ValueError(
            f"task description: version {description.get('version')!r} is not {DESCRIPTION_VERSION}"
        )
    run_file = description.get("run_file")
    if not isinstance(run_file, str):
        raise ValueError(f"task description: run_file {run_file!r} is not a file name")
    try:
        manifest = Manifest.model_validate(description.get("manifest"))
    except ValidationError as error:
        raise ManifestError(f"task description: manifest: {error}") from None
    return SessionTask(manifest, config, run_file, emit=emit, publish=publish, manifest_sink=None)
