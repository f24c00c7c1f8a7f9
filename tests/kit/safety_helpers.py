"""Test helpers for the safety layer: scripted sources and seam, a recording robot, and checks.

- :class:`ScriptedBodySource` / :class:`ScriptedJoystickSource`: body and joystick sources driven by
  functions of the daemon time. Like the real adapters they hand out the *latest* sample (the same
  object again when nothing new arrived, so its age grows), stamp on receipt with the tick's time and
  report their own health.
- :class:`SettableBodySource` / :class:`SettableJoystickSource`: sources whose latest sample the test
  sets by hand (any stamp), for the guards' age rules.
- :class:`ScriptedInputs`: the input seam (``daemon.sense.input_frame.InputReader``) with a scripted
  body pose and joystick velocity in W; the samples pass the real guards (acquisition run, ages,
  rest gate), and the seam counts the pipeline's ``require_joystick_rest`` / ``forget_body`` calls.
- :func:`body_verdict` / :func:`joystick_verdict` / :func:`input_frame`: a hand-made
  :class:`InputFrame` for a test that wants to state the guards' verdicts directly.
- :class:`kit.robot_tap.RobotTap` (also as ``RecordingRobot``): stands between the pipeline and a
  robot adapter and keeps what crossed the seam (commands with their times, feedback, stops).
- :func:`scripted_pipeline`, :func:`arm`: a pipeline on the fake robot, and arming it.
- :func:`assert_commands_within_caps`, :func:`assert_still_until_armed`: the output guarantees.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from adapters.base import JoystickSample, PoseSample
from adapters.joystick_mapping import axes_matrix
from adapters.loopback.fake_robot import FakeRobot
from common.arrays import FloatArray
from common.rotations import RigidPose, quat_to_matrix
from common.vocabulary import ControlMode
from daemon.config.models import Config
from daemon.control.link_controller import LinkController
from daemon.control.robot_model import RobotModel
from daemon.limit.output_limiter import OutputLimits
from daemon.pipeline import ControlPipeline
from daemon.runtime import robot_description
from daemon.sense.input_frame import InputFrame, InputReader, LiveInputs
from daemon.sense.input_guard import (
    BODY_DROP_REASONS,
    JOYSTICK_DROP_REASONS,
    BodyGuardResult,
    BodyState,
    JoystickGuardResult,
    JoystickState,
)
from daemon.sense.pointer import PointerReader
from protocol.state import StateMessage

from .robot_tap import RobotTap

BodyScript = Callable[[float], RigidPose | None]
VelocityScript = Callable[[float], FloatArray]

SCRIPTED_JOYSTICK_GAIN_M_S = 0.5
"""Full-deflection speed of the scripted joystick [m/s] (the config's largest), so that every
scripted velocity up to it maps to a deflection within the device's range."""


def at_rest(t_s: float) -> FloatArray:
    """The joystick script of a hand that rests: zero velocity at every time."""
    return np.zeros(3)


# Sources -------------------------------------------------------------------------------------------
class ScriptedBodySource:
    """A body pose source (``BodyPoseSource``) whose pose is a function of the daemon time.

    ``pose_at(t)`` None means no new frame at ``t`` (marker occluded, stream paused): the last sample
    keeps being returned and ages, as from a real adapter's latest-value slot.

    Args:
        pose_at: T_{W -> E_H} at a daemon time [s], or None.
        health: the adapter's problem report (``relocalized``, ...), None while it works; may be
            changed by the test at any time.
    """

    def __init__(self, pose_at: BodyScript, health: str | None = None) -> None:
        self.pose_at = pose_at
        self.health_text = health
        self.frames_sent = 0
        self.opened = 0
        self.closed = 0
        self._last: PoseSample | None = None
        self._last_time_s: float | None = None

    def open(self) -> None:
        self.opened += 1

    def close(self) -> None:
        self.closed += 1

    def latest(self, now_s: float) -> PoseSample | None:
        if self._last_time_s != now_s:  # one frame per tick, however often it is asked
            self._last_time_s = now_s
            pose = self.pose_at(now_s)
            if pose is not None:
                self.frames_sent += 1
                self._last = PoseSample(
                    np.array(pose.position, dtype=np.float64),
                    np.array(pose.quat_xyzw, dtype=np.float64),
                    receive_time_s=now_s,
                    frame_number=self.frames_sent,
                )
        return self._last

    def health(self, now_s: float) -> str | None:
        return self.health_text


class ScriptedJoystickSource:
    """A joystick source (``JoystickSource``) whose deflection is a function of the daemon time.

    The device reports every tick (like the simulated joystick); ``deflection_at(t)`` None means no
    report at ``t`` (the last one stays, and a non-zero one goes stale).

    Args:
        deflection_at: deflection per device axis (about -1..1) at a daemon time [s], or None.
        buttons_at: pressed buttons at a daemon time (none pressed if None).
        health: the adapter's problem report (``unplugged``), None while it works; may be changed.
    """

    def __init__(
        self,
        deflection_at: Callable[[float], FloatArray | None],
        buttons_at: Callable[[float], tuple[bool, ...]] | None = None,
        health: str | None = None,
    ) -> None:
        self.deflection_at = deflection_at
        self.buttons_at = buttons_at
        self.health_text = health
        self.opened = 0
        self.closed = 0
        self._last: JoystickSample | None = None
        self._last_time_s: float | None = None

    def open(self) -> None:
        self.opened += 1

    def close(self) -> None:
        self.closed += 1

    def latest(self, now_s: float) -> JoystickSample | None:
        if self._last_time_s != now_s:
            self._last_time_s = now_s
            deflection = self.deflection_at(now_s)
            if deflection is not None:
                buttons = () if self.buttons_at is None else self.buttons_at(now_s)
                self._last = JoystickSample(np.array(deflection, dtype=np.float64), buttons, now_s)
        return self._last

    def health(self, now_s: float) -> str | None:
        return self.health_text


@dataclass
class SettableBodySource:
    """A body pose source whose latest sample (and health) the test sets directly, stamps and all."""

    sample: PoseSample | None = None
    health_text: str | None = None

    def open(self) -> None: ...

    def close(self) -> None: ...

    def latest(self, now_s: float) -> PoseSample | None:
        return self.sample

    def health(self, now_s: float) -> str | None:
        return self.health_text


@dataclass
class SettableJoystickSource:
    """A joystick source whose latest sample (and health) the test sets directly."""

    sample: JoystickSample | None = None
    health_text: str | None = None

    def open(self) -> None: ...

    def close(self) -> None: ...

    def latest(self, now_s: float) -> JoystickSample | None:
        return self.sample

    def health(self, now_s: float) -> str | None:
        return self.health_text


# The seam ------------------------------------------------------------------------------------------
class ScriptedInputs:
    """The input seam, scripted: body pose and joystick velocity in W as functions of time.

    Both pass the same guards as live inputs (``config.inputs.*_age_limits``, ``config.safety``): a
    body pose is usable only after ``safety.reacquire_frames`` consecutive frames, goes stale with age
    when the script returns None, and must be re-acquired after :meth:`forget_body`; the joystick is
    gated until seen at rest, at start and after :meth:`require_joystick_rest`.

    The scripts may be replaced between ticks (``inputs.body_script = ...``): the guards keep their
    state, as a person who keeps standing there would.

    Args:
        config: the daemon configuration (age limits and safety thresholds).
        body: T_{W -> E_H} at a daemon time, or None (no new frame).
        joystick: the joystick velocity in W at a daemon time [m/s], each component at most
            :data:`SCRIPTED_JOYSTICK_GAIN_M_S`; exactly what the control law receives (no deadband).
    """

    def __init__(self, config: Config, body: BodyScript, joystick: VelocityScript = at_rest) -> None:
        self.body_script = body
        self.joystick_script = joystick
        mapping = config.inputs.joystick_mapping.model_copy(
            update={"gain_m_s": SCRIPTED_JOYSTICK_GAIN_M_S, "deadband": 0.0}
        )
        self._world_to_device = axes_matrix(mapping.axes_in_world).T  # a signed permutation
        self.body_source = ScriptedBodySource(lambda t: self.body_script(t))
        self.joystick_source = ScriptedJoystickSource(self._deflection)
        self._live = LiveInputs(
            self.body_source,
            self.joystick_source,
            mapping,
            config.inputs.body_age_limits,
            config.inputs.joystick_age_limits,
            config.safety,
        )
        self.frames: list[InputFrame] = []
        self.joystick_rest_requests = 0
        self.body_forgets = 0

    def _deflection(self, t_s: float) -> FloatArray:
        velocity = np.asarray(self.joystick_script(t_s), dtype=np.float64)
        return np.asarray(self._world_to_device @ velocity / SCRIPTED_JOYSTICK_GAIN_M_S, dtype=np.float64)

    def read(self, now_s: float) -> InputFrame:
        frame = self._live.read(now_s)
        self.frames.append(frame)
        return frame

    def require_joystick_rest(self) -> None:
        self.joystick_rest_requests += 1
        self._live.require_joystick_rest()

    def forget_body(self) -> None:
        self.body_forgets += 1
        self._live.forget_body()

    def set_joystick_gain_m_s(self, gain_m_s: float) -> None:
        self._live.set_joystick_gain_m_s(gain_m_s)


# Hand-made verdicts --------------------------------------------------------------------------------
def body_verdict(
    sample: PoseSample | None,
    state: BodyState = "fresh",
    age_s: float | None = 0.0,
    dropped: Mapping[str, int] | None = None,
) -> BodyGuardResult:
    """A body guard verdict as the guard would give it (the sample only when fresh or decelerating)."""
    counts = dict.fromkeys(BODY_DROP_REASONS, 0) | dict(dropped or {})
    usable = sample if state in ("fresh", "decelerate") else None
    return BodyGuardResult(
        usable,
        state,
        None if sample is None else age_s,
        None if sample is None else sample.frame_number,
        0,
        MappingProxyType(counts),
        None,
    )


def joystick_verdict(
    deflection: Sequence[float] = (0.0, 0.0, 0.0),
    state: JoystickState = "at_rest",
    needs_rest: bool = False,
    health: str | None = None,
    buttons: tuple[bool, ...] = (),
    age_s: float | None = 0.0,
) -> JoystickGuardResult:
    """A joystick guard verdict (the deflection is zeroed unless fresh and not gated, like the guard)."""
    raw = np.array(deflection, dtype=np.float64)
    usable = raw if state == "fresh" and not needs_rest else np.zeros(3)
    usable.setflags(write=False)
    return JoystickGuardResult(
        usable,
        bool(np.all(raw == 0.0)),
        state,
        needs_rest,
        health,
        buttons,
        MappingProxyType(dict.fromkeys(JOYSTICK_DROP_REASONS, 0)),
        age_s,
    )


def input_frame(
    t_s: float,
    pose: RigidPose | None,
    joystick_velocity_in_world: Sequence[float] = (0.0, 0.0, 0.0),
    body: BodyGuardResult | None = None,
    joystick: JoystickGuardResult | None = None,
    body_health: str | None = None,
) -> InputFrame:
    """An :class:`InputFrame` with a fresh body at ``pose`` (or missing if None) unless ``body`` says
    otherwise, and a joystick at rest unless ``joystick`` says otherwise."""
    if body is None:
        sample = None if pose is None else PoseSample(pose.position, pose.quat_xyzw, t_s)
        body = body_verdict(sample, "fresh" if sample is not None else "missing")
    usable_pose = None
    if body.sample is not None and body_health is None:
        usable_pose = RigidPose.from_position_quat(body.sample.position_in_world, body.sample.quat_xyzw)
    return InputFrame(
        t_s,
        body,
        joystick if joystick is not None else joystick_verdict(),
        usable_pose,
        np.array(joystick_velocity_in_world, dtype=np.float64),
        body_health,
    )


# The robot seam: the kit's one tap (named RecordingRobot where test_pipeline_step.py imports it).
RecordingRobot = RobotTap


def scripted_pipeline(
    config: Config,
    inputs: InputReader,
    lag_s: float = 0.0,
    latency_s: float = 0.0,
    pointer: PointerReader | None = None,
) -> tuple[ControlPipeline, RobotTap]:
    """A pipeline on ``inputs`` without a trial, driving a recorded fake robot.

    Args:
        config: the configuration (see :func:`mode_config`).
        inputs: the input seam (a :class:`ScriptedInputs` or a LiveInputs).
        lag_s / latency_s: the fake robot's velocity lag and command latency [s].
        pointer: the attach gesture's pointer (a gaze pointer with its source); the configured one if None.
    """
    model = RobotModel(config.robot.model)
    recorder = RobotTap(FakeRobot(robot_description(config, model), lag_s=lag_s, latency_s=latency_s))
    return ControlPipeline(config, model, inputs, recorder, pointer=pointer), recorder


def control_law(config: Config, model: RobotModel | None) -> LinkController:
    """The control law the pipeline builds for ``config`` and ``model``, alone (one ``OutputLimits``)."""
    limits = OutputLimits.from_config(config, model if model is not None else RobotModel(config.robot.model))
    return LinkController(config, limits.servo_limits, limits.allowed_space, model)


def arm(pipeline: ControlPipeline, now_s: float) -> StateMessage:
    """Ask to arm, run the tick at ``now_s`` [s] that executes it, and insist that it was accepted."""
    request = pipeline.request_arm("test")
    state = pipeline.step(now_s)
    assert request.reply is not None and request.reply.accepted, request.reply
    assert state.status == "armed" and state.stop_reason is None
    return state


def mode_config(mode: ControlMode, **sections: Any) -> Config:
    """The config of a scripted pipeline: ``mode``, no Zenoh, no trial, plus ``sections``."""
    return Config.model_validate(
        {"zenoh": {"enabled": False}, "control": {"mode": mode}, "task": {"enabled": False}, **sections}
    )


# Output guarantees ---------------------------------------------------------------------------------
def assert_commands_within_caps(
    recorder: RobotTap, model: RobotModel, config: Config, slack: float = 1e-9
) -> float:
    """Every command sent was finite and under the joint, Cartesian and angular caps at the Jacobian
    of the feedback read in the same tick. Returns the peak linear effector speed [m/s]."""
    control = config.control
    joint_caps = np.minimum(model.velocity_limits_rad_s, control.joint_speed_limit_rad_s)
    assert len(recorder.sent) == len(recorder.feedback), "one feedback reading and one command per tick"
    peak_linear = 0.0
    for (_, command), feedback in zip(recorder.sent, recorder.feedback, strict=True):
        assert command.shape == (model.joint_count,)
        assert np.all(np.isfinite(command)), command
        assert np.all(np.abs(command) <= joint_caps * (1.0 + slack)), command
        _, jacobian = model.effector_pose_and_jacobian(feedback.positions_rad)
        twist = jacobian @ command
        linear = float(np.linalg.norm(twist[:3]))
        assert linear <= control.cartesian_speed_limit_m_s * (1.0 + slack)
        assert np.linalg.norm(twist[3:]) <= control.angular_speed_limit_rad_s * (1.0 + slack)
        peak_linear = max(peak_linear, linear)
    return peak_linear


def assert_still_until_armed(states: Sequence[StateMessage], commands: Sequence[FloatArray]) -> int:
    """No command before the first ``armed`` state was anything but exactly zero (and the state
    shows the command that was sent). Returns the index of the first armed tick (len if none)."""
    assert len(states) == len(commands)
    first_armed = next((k for k, state in enumerate(states) if state.status == "armed"), len(states))
    for state, command in zip(states[:first_armed], commands[:first_armed], strict=True):
        assert state.status != "armed"
        assert not np.any(command), (state.t, state.status, command)
        assert not any(state.joint_velocity_command)
    return first_armed


def published_clearance(state: StateMessage) -> float:
    """The least distance [m] by which any published arm point's sphere is outside any published box
    (negative: inside), from the state message's ``keep_out`` alone, as a display or a checker reads
    it: a point is outside a box while, in the box's axes, some coordinate exceeds the half extent plus
    the radius."""
    assert state.keep_out is not None
    least = np.inf
    for box in state.keep_out.boxes:
        axes = quat_to_matrix(np.array(box.quat_xyzw))
        half = np.array(box.half_extents_m)
        for point in state.keep_out.arm_points:
            in_box = axes.T @ (np.array(point.position_in_world) - np.array(box.center_in_world))
            least = min(least, float(np.max(np.abs(in_box) - half - point.radius_m)))
    return float(least)
