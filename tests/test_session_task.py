"""daemon.session.session_task: the session's phases and commands, with a fake TaskControl (every decision
visible), then through a real pipeline (the kept gain scales the joystick velocity) and a replay's rebuild."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest
from kit.safety_helpers import SettableBodySource, SettableJoystickSource

from adapters.base import JoystickSample
from adapters.loopback.fake_robot import FakeRobot
from daemon.config.models import Config
from daemon.control.robot_model import RobotModel
from daemon.pipeline import ControlPipeline
from daemon.runtime import robot_description
from daemon.sense.input_frame import LiveInputs
from daemon.session.manifest import Manifest, mark_interrupted, new_manifest
from daemon.session.session_task import SessionTask, session_task_from_description
from daemon.task.task import TaskView
from protocol.session import SessionMessage, decode_session, encode_session

CENTER = np.array([0.5, 0.0, 0.4])
TICK_S = 0.01


@dataclass
class FakeControl:
    """The TaskControl of a pipeline, reduced to what the task asked."""

    mode: str = "dual"
    status: str = "disarmed"
    refuse_mode: str | None = None
    calls: list[tuple[str, object]] = field(default_factory=list)

    def set_mode(self, mode: str) -> str | None:
        if self.refuse_mode is not None:
            return self.refuse_mode
        self.mode = mode
        self.calls.append(("mode", mode))
        return None

    def reattach(self) -> None:
        self.calls.append(("reattach", None))

    def set_joystick_gain_m_s(self, gain_m_s: float) -> None:
        self.calls.append(("gain", gain_m_s))

    def stop(self, reason: str) -> None:
        self.calls.append(("stop", reason))
        if self.status == "armed":
            self.status = "disarmed"  # the ramp, in one step


@dataclass
class Session:
    task: SessionTask
    control: FakeControl
    events: list[tuple[str, str, float]] = field(default_factory=list)
    messages: list[SessionMessage] = field(default_factory=list)
    manifests: list[Manifest] = field(default_factory=list)
    t_s: float = 0.0

    def tick(self, effector: np.ndarray = CENTER, ticks: int = 1) -> None:
        for _ in range(ticks):
            view = TaskView(self.t_s, round(self.t_s / TICK_S), self.control.status, effector)  # type: ignore[arg-type]
            self.task.update(view, self.control)  # type: ignore[arg-type]
            self.t_s += TICK_S

    def command(self, name: str, argument: str | None = None) -> str | None:
        return self.task.execute(name, argument, self.t_s, self.control)  # type: ignore[arg-type]

    def arm(self, effector: np.ndarray = CENTER) -> None:
        self.control.status = "armed"
        self.task.on_arm(effector, self.t_s, self.control)  # type: ignore[arg-type]

    def reach_all_targets(self) -> None:
        """Put the effector on each target until the trial is over (dwell 0.2 s each)."""
        while self.task.phase == "trial":
            trial = self.task.trial
            assert trial is not None and trial.current_target is not None
            self.tick(trial.current_target)


def _config(**session: object) -> Config:
    return Config.model_validate(
        {
            "zenoh": {"enabled": False},
            "task": {"sphere_targets": 2, "dwell_s": 0.2, "sphere_radius_m": 0.05},
            "session": {"schedule": ["joystick", "body", "dual"], **session},
        }
    )


def _session(config: Config | None = None, manifest: Manifest | None = None) -> Session:
    config = config if config is not None else _config()
    manifest = manifest if manifest is not None else new_manifest("P01", config.session, "now")
    holder: list[Session] = []
    task = SessionTask(
        manifest,
        config,
        "run-001.mcap",
        emit=lambda kind, detail, t_s: holder[0].events.append((kind, detail, t_s)),
        publish=lambda message, t_s: holder[0].messages.append(message),
        manifest_sink=lambda manifest: holder[0].manifests.append(manifest),
    )
    holder.append(Session(task, FakeControl()))
    return holder[0]


def _kinds(session: Session, kind: str) -> list[str]:
    return [detail for k, detail, _ in session.events if k == kind]


def _familiarise(session: Session, presses: int = 1) -> None:
    session.tick()
    for _ in range(presses):
        assert session.command("gain") is None
    assert session.command("keep") is None


def test_a_whole_session_runs_its_phases_in_order() -> None:
    session = _session()
    session.tick()
    assert session.task.phase == "familiarisation" and session.control.mode == "joystick"
    assert ("gain", 0.2) in session.control.calls
    session.arm()
    assert session.command("gain") is None and session.command("gain", "0.1") is None
    assert session.command("next") == "familiarisation_not_kept"
    assert session.command("keep") is None
    assert session.control.calls[-1] == ("stop", "familiarisation_done")
    assert session.task.manifest.gain_m_s == 0.1 and session.task.phase == "rest"
    assert session.task.manifest.familiarisation.gains_tried_m_s == [0.2, 0.3, 0.1]
    for index, mode in enumerate(["joystick", "body", "dual"]):
        assert session.command("next") is None
        assert session.control.mode == mode and session.task.phase == "trial"
        assert session.task.trial is None  # no target until the participant arms
        session.tick(ticks=3)
        session.arm(CENTER + 0.001 * index)
        session.reach_all_targets()
        assert session.control.calls[-1] == ("stop", "trial_done")
        assert session.task.manifest.trials[index].status == "complete"
    assert session.task.done and session.task.manifest.done
    assert _kinds(session, "session")[-1] == "end: 3 trials complete"
    assert len([d for d in _kinds(session, "target") if d.startswith("validated")]) == 12
    assert len([d for d in _kinds(session, "target") if d.startswith("shown")]) == 12
    # Every trial's sphere is the first trial's (sphere_center: first_trial_arm).
    assert session.task.manifest.sphere_center_in_world_m == tuple(CENTER)
    assert session.messages[-1].phase == "done" and session.messages[-1].trials_complete == 3
    assert session.manifests[-1] == session.task.manifest
    assert session.command("next") == "session_done"


def test_a_target_not_reached_within_the_time_limit_is_missed_and_the_next_one_shown() -> None:
    """session.target_time_limit_s (a campaign's participant who cannot reach a target): the target is
    missed at the limit, the next appears on the same tick, and the trial ends when all are done."""
    session = _session(_config(familiarisation=False, target_time_limit_s=0.5, schedule=["bubble"]))
    session.tick()
    assert session.command("next") is None and session.control.mode == "bubble"
    session.arm()
    session.tick(CENTER + 1.0, ticks=50)  # far from every target: shown at the first, 0.49 s ago
    assert _kinds(session, "target") == ["shown 0 (Bubble 1)"]
    session.tick(CENTER + 1.0)
    assert _kinds(session, "target")[-2:] == ["missed 0 after 0.500 s (Bubble 1)", "shown 1 (Bubble 1)"]
    session.reach_all_targets()  # the other three are reached
    attempt = session.task.manifest.trials[0].attempts[-1]
    assert (attempt.targets_reached, attempt.targets_missed, attempt.status) == (3, 1, "complete")
    assert _kinds(session, "trial")[-1] == "end 0 Bubble 1: 3 targets, 1 missed, complete"
    assert session.task.done


def test_each_trial_arm_centres_every_trial_on_its_own_arm() -> None:
    session = _session(_config(sphere_center="each_trial_arm", familiarisation=False))
    session.tick()
    centres = []
    for offset in (0.0, 0.03):
        session.command("next")
        session.arm(CENTER + offset)
        centres.append(session.task.manifest.sphere_center_in_world_m)
        session.reach_all_targets()
    assert centres[1] is not None and centres[0] is not None
    assert np.allclose(np.subtract(centres[1], centres[0]), 0.03)


def test_abort_stops_and_the_trial_is_pending_again() -> None:
    session = _session()
    _familiarise(session)
    session.command("next")
    session.arm()
    trial = session.task.trial
    assert trial is not None and trial.current_target is not None
    session.tick(trial.current_target, ticks=30)  # the first target validated
    assert session.command("abort") is None
    assert session.control.calls[-1] == ("stop", "trial_aborted")
    entry = session.task.manifest.trials[0]
    assert entry.status == "aborted" and entry.attempts[-1].targets_reached == 1
    assert session.task.trial is None and session.task.phase == "rest"
    assert session.messages[-1].target_index is None and session.messages[-1].trial_index == 0
    assert session.command("abort") == "no_trial_running"
    assert session.command("next") is None  # the aborted trial again, from its first target
    session.arm()
    assert session.task.trial is not None and session.task.trial.current_index == 0
    assert len(session.task.manifest.trials[0].attempts) == 2


def test_redo_repeats_the_last_finished_trial() -> None:
    session = _session()
    _familiarise(session)
    assert session.command("redo") == "nothing_to_redo"
    session.command("next")
    session.arm()
    assert session.command("redo") == "trial_running"
    session.reach_all_targets()
    assert session.command("redo") is None
    assert session.control.mode == "joystick" and session.task.phase == "trial"
    session.arm()
    session.reach_all_targets()
    entry = session.task.manifest.trials[0]
    assert [a.redo for a in entry.attempts] == [False, True] and entry.status == "complete"
    assert session.command("next") is None and session.control.mode == "body"
    assert any("redo" in detail for detail in _kinds(session, "trial"))


def test_an_aborted_or_interrupted_redo_leaves_the_trial_complete() -> None:
    session = _session()
    _familiarise(session)
    session.command("next")
    session.arm()
    session.reach_all_targets()
    assert session.command("redo") is None
    session.arm()
    assert session.task.manifest.trials[0].status == "running"
    assert session.command("abort") is None
    entry = session.task.manifest.trials[0]
    assert [(a.status, a.redo) for a in entry.attempts] == [("complete", False), ("aborted", True)]
    assert entry.status == "complete" and entry.attempts[-1].end_s == pytest.approx(session.t_s)
    assert _kinds(session, "trial")[-1].endswith("the trial stays complete (a redo)")
    assert session.messages[-1].trials_complete == 1 and session.messages[-1].trial_index == 1
    assert session.task.manifest.next_trial() == 1 and session.task.manifest.last_finished == 0
    # A redo cut by the end of the run: the trial stays complete too.
    assert session.command("redo") is None
    session.task.end_run(session.t_s)
    assert [a.status for a in entry.attempts] == ["complete", "aborted", "interrupted"]
    assert session.task.manifest.trials[0].status == "complete"
    # The trial that completes the session ends it: there is no rest in which to redo it.
    for _ in range(2):
        session.command("next")
        session.arm()
        session.reach_all_targets()
    assert session.task.done and session.command("redo") == "session_done"


def test_next_while_armed_reshapes_the_link_and_shows_the_targets_at_once() -> None:
    session = _session()
    _familiarise(session)
    session.control.status = "armed"
    session.tick(CENTER + 0.01)
    assert session.command("next") is None
    assert ("reattach", None) in session.control.calls
    trial = session.task.trial
    assert trial is not None and np.allclose(trial.targets_in_world[1], CENTER + 0.01)


def test_refusals_name_their_reason_and_change_nothing() -> None:
    session = _session()
    assert session.command("next") == "session_not_started"
    session.tick()
    assert session.command("gain", "0.25") == "bad_gain:0.25 (allowed: next, 0.1, 0.15, 0.2, 0.3, 0.4)"
    assert session.command("gain", "nan") is not None
    assert session.command("abort") == "no_trial_running"
    session.command("keep")
    assert session.command("gain") == "not_in_familiarisation"
    assert session.command("keep") == "not_in_familiarisation"
    session.control.status = "stopping"
    assert session.command("next") == "stopping"
    session.control.status = "disarmed"
    session.control.refuse_mode = "body_stale"
    before = session.task.manifest.model_copy(deep=True)
    assert session.command("next") == "body_stale"
    assert session.task.manifest == before and session.task.phase == "rest"


def test_a_resumed_session_skips_the_familiarisation_and_redoes_the_interrupted_trial() -> None:
    config = _config()
    first = _session(config)
    _familiarise(first, presses=2)
    first.command("next")
    first.arm()
    first.reach_all_targets()
    first.command("next")
    first.arm()
    first.tick(ticks=5)
    crashed = first.manifests[-1].model_copy(deep=True)  # what session.json held at the kill
    assert crashed.trials[1].status == "running"
    assert mark_interrupted(crashed) == ["Body 1"]
    resumed = _session(config, crashed)
    resumed.tick()
    assert resumed.task.phase == "rest" and resumed.control.calls == [("gain", 0.4)]
    assert resumed.messages[-1].trial_index == 1 and resumed.messages[-1].gain_kept
    resumed.command("next")
    resumed.arm(CENTER + 0.02)  # the sphere stays the first trial's
    trial = resumed.task.trial
    assert trial is not None and np.allclose(trial.targets_in_world[1], CENTER)
    resumed.reach_all_targets()
    entry = resumed.task.manifest.trials[1]
    assert [a.status for a in entry.attempts] == ["interrupted", "complete"]
    assert resumed.task.manifest.trials[0].status == "complete"


def test_the_end_of_a_run_interrupts_the_trial_under_way() -> None:
    session = _session()
    _familiarise(session)
    session.command("next")
    session.task.end_run(session.t_s)
    assert session.task.manifest.trials[0].status == "interrupted"
    assert session.task.manifest.next_trial() == 0


def test_a_replay_rebuilds_the_task_as_it_started_and_it_decides_the_same() -> None:
    config = _config()
    first = _session(config)
    description = first.task.describe()
    script = [("tick", None), ("gain", None), ("keep", None), ("next", None), ("arm", None), ("reach", None)]

    def play(session: Session) -> list[tuple[str, str, float]]:
        for step, _ in script:
            if step == "tick":
                session.tick()
            elif step == "arm":
                session.arm()
            elif step == "reach":
                session.reach_all_targets()
            else:
                session.command(step)
        return session.events

    recorded = play(first)
    assert first.task.describe() == description  # the start, not the present
    events: list[tuple[str, str, float]] = []
    rebuilt = session_task_from_description(description, config, lambda *e: events.append(e), None)
    assert rebuilt.describe() == description
    replayed = play(Session(rebuilt, FakeControl(), events=events))
    assert replayed == recorded
    with pytest.raises(ValueError, match="kind 'free'"):
        session_task_from_description({"kind": "free"}, config, None, None)
    with pytest.raises(ValueError, match="manifest"):
        session_task_from_description({**description, "manifest": {"participant": 1}}, config, None, None)


def test_the_session_message_round_trips() -> None:
    session = _session()
    _familiarise(session)
    session.command("next")
    session.arm()
    session.tick()
    message = session.messages[-1]
    assert message.phase == "trial" and message.target_index == 0 and message.target_count == 4
    assert message.trial_name == "Joystick 1" and message.attempt == 1
    assert decode_session(encode_session(message)) == message


def test_the_kept_gain_scales_the_joystick_velocity_through_the_pipeline() -> None:
    config = _config()
    model = RobotModel(config.robot.model)
    joystick = SettableJoystickSource(JoystickSample(np.zeros(3), (), receive_time_s=0.0))
    inputs = LiveInputs(
        SettableBodySource(),
        joystick,
        config.inputs.joystick_mapping,
        config.inputs.body_age_limits,
        config.inputs.joystick_age_limits,
        config.safety,
    )
    robot = FakeRobot(robot_description(config, model), lag_s=0.0, latency_s=0.0)
    task = SessionTask(new_manifest("P01", config.session, "now"), config, "run-001.mcap")
    pipeline = ControlPipeline(config, model, inputs, robot, task)
    speeds = {}
    t_s = 0.0
    for command in (None, ("gain", "0.4"), ("gain", "next"), ("keep", None)):
        if command is not None:
            request = pipeline.commands.submit(command[0], command[1], "test")
        pipeline.step(t_s)
        if command is not None:
            assert request.reply is not None and request.reply.accepted, request.reply
        t_s += TICK_S
        joystick.sample = JoystickSample(np.array([1.0, 0.0, 0.0]), (), receive_time_s=t_s)
        speeds[task.gain_m_s] = float(np.linalg.norm(inputs.read(t_s).joystick_velocity_in_world))
        joystick.sample = JoystickSample(np.zeros(3), (), receive_time_s=t_s)
        t_s += TICK_S
    assert task.manifest.gain_m_s == 0.1  # 0.4, then next wraps to the first
    assert speeds[0.4] == pytest.approx(2 * speeds[0.2]) and speeds[0.1] == pytest.approx(speeds[0.2] / 2)
    assert speeds[0.2] > 0.0
