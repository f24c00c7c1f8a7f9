"""The typed values one tick passes forward: sense -> decide -> control -> limit -> act and report.

Each stage of :meth:`daemon.pipeline.ControlPipeline.step` takes the values of the stages before it and
returns its own; none reaches back into an earlier stage's state. All poses are in the world frame W.
"""

from __future__ import annotations

from dataclasses import dataclass

from adapters.base import JointFeedback
from common.arrays import FloatArray
from common.rotations import RigidPose
from common.vocabulary import Status
from daemon.control.virtual_link import LinkOutput
from daemon.decide.attach import NO_GESTURE, GestureView
from daemon.sense.input_frame import InputFrame


@dataclass(frozen=True, slots=True)
class Sensed:
    """What the tick read, each input once, validated once.

    Attributes:
        now_s: the tick's daemon time [s].
        dt_s: time since the previous tick, clamped to [0, loop.max_dt_s] [s].
        frame: the inputs (body, joystick, buttons) through their guards.
        feedback: the arm's last finite joint reading (stale or faulted included; the model's start pose
            until the first).
        robot_issue: why the reading cannot be trusted (``robot_error:...``, ``robot_fault:...``,
            ``robot_feedback_stale``, ``robot_feedback_non_finite``, ``robot_feedback_missing``), or None.
        effector_pose_in_world: the effector's pose from the joints [m].
        jacobian_in_world: its 6 x n Jacobian (linear rows, then angular) in W.
    """

    now_s: float
    dt_s: float
    frame: InputFrame
    feedback: JointFeedback
    robot_issue: str | None
    effector_pose_in_world: RigidPose
    jacobian_in_world: FloatArray


@dataclass(frozen=True, slots=True)
class Decision:
    """What the supervisor decided for this tick, after faults, reports, commands and buttons.

    Attributes:
        status_before: the status the tick started in.
        status: the status the command is made for (``armed`` runs the control law).
        reasons: what the inputs and the stall check report this tick (status codes).
        stop_time_left_s: while stopping, time to the nearest zero deadline of an input the mode uses [s];
            None when not stopping or when no input has a deadline.
        cut_reason: while stopping, the input past its zero deadline (the command must be exactly zero
            now, ramp or not), else None.
        attached: the virtual link drives the arm (``control.attach``); detached, the arm holds still.
        gesture: the attach gesture this tick (its dwell on the effector).
    """

    status_before: Status
    status: Status
    reasons: tuple[str, ...]
    stop_time_left_s: float | None
    cut_reason: str | None = None
    attached: bool = True
    gesture: GestureView = NO_GESTURE


@dataclass(frozen=True, slots=True)
class Control:
    """The control law's output: the link as shown, and the servo's raw joint velocities [rad/s].

    Attributes:
        link_output: the desired point, link and joystick velocity in W.
        raw_rad_s: the servo's command before the limiter (zero when not armed).
        reasons: what acted in the law (``link_holding``, ``target_workspace:z_max``, ``speed_limited``).
    """

    link_output: LinkOutput
    raw_rad_s: FloatArray
    reasons: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Output:
    """The command that leaves the limiter, always finite, and what the limiter did.

    Attributes:
        command_rad_s: the joint velocities to send [rad/s].
        reasons: every limit stage that acted, in order, and a stop cut.
        condition_number: of the Jacobian; inf when singular or not trusted.
    """

    command_rad_s: FloatArray
    reasons: tuple[str, ...]
    condition_number: float
