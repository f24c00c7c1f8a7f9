"""The ``bodylink/state`` message: what the daemon publishes every tick for the AR display and viewers.

Frames: every ``*_in_world`` field is in the common world frame W (in the loopback default W is the
robot base frame); ``link_in_body`` is in the body frame E_H. Units: metres, radians, seconds.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from common.errors import BodylinkError
from common.vocabulary import ControlMode, OrientationSource, Status
from protocol.codec import decode_bounded

SCHEMA_VERSION: Literal[2] = 2

Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]


class StateCodecError(BodylinkError, ValueError):
    """A payload that is not a valid :class:`StateMessage` (malformed, oversized, non-finite, ...)."""


class _Frozen(BaseModel):
    # allow_inf_nan=False: a NaN or Infinity literal from a peer is an invalid message, not a number.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class PoseMessage(_Frozen):
    position: Vector3 = Field(description="origin in W [m]")
    quat_xyzw: Quaternion = Field(description="orientation in W, unit quaternion (x, y, z, w)")


class TargetMessage(_Frozen):
    index: int = Field(ge=0, description="0-based index of the target in the trial")
    position_in_world: Vector3 = Field(description="target center in W [m]")
    radius: float = Field(gt=0.0, description="tolerance sphere radius [m]")


class SourceMessage(_Frozen):
    """The freshness of one input source, as the safety layer judges it this tick."""

    state: str = Field(
        description="what the source is worth now: fresh | decelerate | zero | lost | acquiring | missing "
        "| unhealthy (body: the adapter reports a problem, see health, and its last good sample is at "
        "most the zero age old; never fresh while health is not null); at_rest | fresh | decelerate | "
        "zero | lost | unhealthy | missing (joystick)"
    )
    age_s: float | None = Field(description="age of the newest usable sample, from receipt [s]; null if none")
    frame_number: int | None = Field(description="the sender's frame counter of that sample, if it has one")
    dropped: int = Field(
        ge=0,
        description="messages rejected so far, by the adapter (malformed packets, payloads) and by the "
        "safety layer's guard (non-finite, bad quaternion, jump, ...)",
    )
    health: str | None = Field(description="the adapter's own problem report (unplugged, ...), null if none")
    last_drop_reason: str | None = Field(
        None,
        description="why the most recent rejected message was rejected, by the adapter (its own reason) "
        "or by the guard (jump, non_finite, quat_norm, ...), whichever rejected one last; null while "
        "nothing was rejected",
    )


class SourcesMessage(_Frozen):
    body: SourceMessage
    joystick: SourceMessage


class BoxMessage(_Frozen):
    """A keep-out box this tick: its centre and axes in W and its half extents along those axes."""

    kind: Literal["fixed", "body"] = Field(
        description="fixed: safety.keep_out_boxes_in_world; body: control.qp.body_boxes, at the body pose"
    )
    index: int = Field(ge=0, description="the box's place in its config list, from 0")
    center_in_world: Vector3 = Field(description="the box's centre in W [m]")
    quat_xyzw: Quaternion = Field(description="the box's axes in W (identity for a fixed box)")
    half_extents_m: Vector3 = Field(description="half its size along its own axes [m]")


class ArmPointMessage(_Frozen):
    """A point of the arm kept out of the boxes (``control.qp.arm_points``), as a sphere."""

    frame: str = Field(description="the robot model's link frame")
    position_in_world: Vector3 = Field(description="the frame's origin in W this tick [m]")
    radius_m: float = Field(ge=0.0, description="the sphere kept out of every box [m]")


class BubbleMessage(_Frozen):
    """Bubble mode: where the body is with respect to the neutral zone around its pose at t0 (the
    headset may draw the zone and show when the tip moves at a rate)."""

    turn_deg: float = Field(ge=0.0, description="the body's turn since the link was attached [deg]")
    displacement_m: float = Field(ge=0.0, description="the body's displacement since then [m]")
    zone_deg: float = Field(gt=0.0, description="the zone's turn (control.bubble.zone_deg) [deg]")
    zone_m: float = Field(gt=0.0, description="the zone's displacement (control.bubble.zone_m) [m]")
    past_zone: bool = Field(description="past the zone: the excess drives the link's tip at the rate")


class AttachMessage(_Frozen):
    """The virtual link's attachment and the attach gesture (``control.attach``): what the headset shows
    (a ring filling around the effector while the wearer's head or gaze dwells on it)."""

    attached: bool = Field(description="the link drives the arm; detached, the arm holds still")
    pointer: Literal["none", "head", "gaze"] = Field(description="what the attach gesture points with")
    on_effector: bool = Field(description="the pointer's ray is on the effector this tick")
    progress: float = Field(ge=0.0, le=1.0, description="the dwell so far over control.attach.dwell_s")
    angle_deg: float | None = Field(
        None, description="the ray's angle from the effector, seen from its origin [deg]; null with no ray"
    )


class OrientationMessage(_Frozen):
    """What turns the effector's desired orientation (``control.orientation.source`` not ``held``)."""

    source: OrientationSource = Field(description="joystick (the cap's rotations) | body (its turn since t0)")
    desired_quat_xyzw: Quaternion = Field(description="the desired effector orientation R* in W (x, y, z, w)")
    angular_velocity_in_world: Vector3 = Field(
        description="the joystick's angular velocity applied this tick [rad/s] (zero with body, or not armed)"
    )
    lead_limited: bool = Field(
        description="R* was held back at control.orientation.lead_limit_deg from the effector's orientation"
    )


class KeepOutMessage(_Frozen):
    """What the QP servo keeps apart this tick: every box and every arm point."""

    boxes: tuple[BoxMessage, ...] = Field(description="the boxes, fixed ones first")
    arm_points: tuple[ArmPointMessage, ...] = Field(description="the arm points and their radii")
    armed_ticks: int = Field(0, ge=0, description="ticks the QP servo commanded the arm since the start")
    limiter_keep_out_ticks: int = Field(
        0,
        ge=0,
        description="of those, the ticks on which the output limiter's keep-out rule still changed the "
        "QP's command (a keep_out:<box>:<face> reason): with the QP it should rarely act",
    )


class StateMessage(_Frozen):
    """One tick of the daemon, as the headset renders it.

    The headset draws: the desired point (light-blue sphere) at ``desired_position_in_world``, the link
    segment from ``body_pose_in_world.position`` to it, the effector (red sphere) at
    ``effector_position_in_world``, and the target sphere.
    """

    schema_version: Literal[2] = SCHEMA_VERSION
    t: float = Field(description="daemon monotonic clock [s]")
    seq: int = Field(ge=0, description="tick counter of the daemon; a gap means ticks not published or lost")
    mode: ControlMode
    status: Status = Field(
        description="disarmed (no motion until an explicit arm) | armed | stopping (a controlled stop "
        "ramps down) | fault (stopped; the operator must clear it)"
    )
    reasons: tuple[str, ...] = Field(
        (),
        description="machine-readable reasons acting now: a source not usable (body_stale, "
        "joystick_unplugged, ...), a limit that scales or halts the motion (cartesian_speed_capped, "
        "singularity_halt, joint_limit:4, workspace:z_min, ...), link_holding",
    )
    stop_reason: str | None = Field(
        description="why the last stop or fault happened (body_stale, operator_stop, robot_fault:...); "
        "null after an arm"
    )
    sources: SourcesMessage = Field(description="freshness of every input source")
    condition_number: float = Field(description="condition number of the Jacobian this tick")
    body_pose_in_world: PoseMessage | None = Field(description="pose of E_H used this tick, null if none")
    link_in_body: Vector3 = Field(description="x_{E_H -> E*}(t): the virtual link in the body frame [m]")
    joystick_velocity_in_world: Vector3 = Field(description="joystick velocity applied this tick [m/s]")
    desired_position_in_world: Vector3 = Field(description="x_{W -> E*}(t), the desired effector point [m]")
    effector_position_in_world: Vector3 = Field(description="forward kinematics of the measured joints [m]")
    joint_positions: tuple[float, ...] = Field(description="measured joint angles, joint_1 first [rad]")
    joint_velocity_command: tuple[float, ...] = Field(description="joint velocities sent this tick [rad/s]")
    target: TargetMessage | None = Field(description="the current target, null when none is shown")
    bubble: BubbleMessage | None = Field(
        None, description="bubble mode's zone and where the body is in it; null in the other modes"
    )
    orientation: OrientationMessage | None = Field(
        None,
        description="the desired orientation and what turns it; null while it is held (the paper's, "
        "control.orientation.source: held)",
    )
    attach: AttachMessage | None = Field(
        None, description="the link's attachment and the attach gesture; null from daemons before it"
    )
    keep_out: KeepOutMessage | None = Field(
        None,
        description="the QP servo's keep-out boxes (body boxes at this tick's body pose, or the last one "
        "seen since the arm) and arm points; null with the pseudo-inverse (control.solver: dls)",
    )


def encode_state(message: StateMessage) -> bytes:
    """JSON bytes of a state message (UTF-8).

    A tick's state goes to several displays (Zenoh, the recording); the message is frozen, so the
    bytes of the last one encoded are kept and handed out again for the same message object.
    """
    last = _last_encoded
    if last[0] is message:
        return last[1]
    payload = message.model_dump_json().encode()
    _remember(message, payload)
    return payload


def _remember(message: StateMessage, payload: bytes) -> None:
    global _last_encoded
    _last_encoded = (message, payload)  # one tuple, replaced whole: safe to read from any thread


_last_encoded: tuple[StateMessage | None, bytes] = (None, b"")


def decode_state(payload: bytes | bytearray | memoryview | str) -> StateMessage:
    """Parse and validate a state message (at most 64 KiB); raises :class:`StateCodecError` on
    anything malformed."""
    return decode_bounded(StateMessage, payload, StateCodecError, "state")
