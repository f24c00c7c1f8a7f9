"""Builds the ``bodylink/state`` message of one tick from the pipeline's numbers."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel

from common.reasons import LimitReason, with_detail
from common.rotations import matrix_to_quat
from common.vocabulary import ControlMode, Status
from daemon.config.attach import Pointer
from daemon.control.keep_out_view import KeepOutView
from daemon.control.orientation import OrientationView
from daemon.control.virtual_link import BubbleState, LinkOutput
from daemon.decide.attach import NO_GESTURE, GestureView
from daemon.sense.input_frame import InputFrame
from protocol.state import (
    SCHEMA_VERSION,
    ArmPointMessage,
    AttachMessage,
    BoxMessage,
    BubbleMessage,
    KeepOutMessage,
    OrientationMessage,
    PoseMessage,
    SourceMessage,
    SourcesMessage,
    StateMessage,
    TargetMessage,
)

M = TypeVar("M", bound=BaseModel)


def construct(model: type[M], **values: Any) -> M:
    """``model.model_construct(**values)`` for a message whose every field is given and was built here
    from checked numbers, at a fraction of its cost (it runs every tick, six times): the same
    instance state pydantic's own ``model_construct`` makes, without its per-field defaults pass.
    A test holds the two equal for every message of the state."""
    message = model.__new__(model)
    object.__setattr__(message, "__dict__", values)
    object.__setattr__(message, "__pydantic_fields_set__", set(values))
    object.__setattr__(message, "__pydantic_extra__", None)
    object.__setattr__(message, "__pydantic_private__", None)
    return message


def vec3(values: np.ndarray) -> tuple[float, float, float]:
    x, y, z = values.tolist()
    return (x, y, z)


def _shown(values: np.ndarray, reasons: list[str], name: str) -> tuple[float, ...]:
    """A vector for the wire: JSON has no NaN, and a message a client cannot decode is lost to it;
    a non-finite value (which never reached the robot) is shown as zero and named in the reasons."""
    numbers: list[float] = np.asarray(values, dtype=np.float64).tolist()
    if all(map(math.isfinite, numbers)):
        return tuple(numbers)
    reasons.append(with_detail(LimitReason.DISPLAY_NON_FINITE, name))
    return tuple(v if math.isfinite(v) else 0.0 for v in numbers)


def _shown3(values: np.ndarray, reasons: list[str], name: str) -> tuple[float, float, float]:
    x, y, z = _shown(values, reasons, name)
    return (x, y, z)


def _keep_out(view: KeepOutView, reasons: list[str], tally: KeepOutTally) -> KeepOutMessage:
    boxes = tuple(
        construct(
            BoxMessage,
            kind=box.kind,
            index=box.index,
            center_in_world=_shown3(box.center_in_world, reasons, "keep_out"),
            quat_xyzw=tuple(_shown(box.quat_xyzw, reasons, "keep_out")),
            half_extents_m=_shown3(box.half_extents_m, reasons, "keep_out"),
        )
        for box in view.boxes
    )
    points = tuple(
        construct(
            ArmPointMessage,
            frame=point.frame,
            position_in_world=_shown3(point.position_in_world, reasons, "keep_out"),
            radius_m=point.radius_m,
        )
        for point in view.arm_points
    )
    return construct(
        KeepOutMessage,
        boxes=boxes,
        arm_points=points,
        armed_ticks=tally.armed_ticks,
        limiter_keep_out_ticks=tally.limiter_keep_out_ticks,
    )


@dataclass(frozen=True, slots=True)
class TickSummary:
    """The safety layer's part of a tick (status, reasons, the last stop's reason)."""

    status: Status
    reasons: tuple[str, ...]
    stop_reason: str | None
    condition_number: float


@dataclass(slots=True)
class KeepOutTally:
    """How often the output limiter's keep-out rule acted behind the QP servo, since the start.

    Attributes:
        armed_ticks: ticks the QP servo commanded the arm (status armed).
        limiter_keep_out_ticks: of those, the ticks with a ``keep_out:<box>:<face>`` limit reason.
    """

    armed_ticks: int = 0
    limiter_keep_out_ticks: int = 0

    def count(self, status: Status, limit_reasons: tuple[str, ...]) -> None:
        """Count one tick made for ``status`` with the limiter's ``limit_reasons``."""
        if status != "armed":
            return
        self.armed_ticks += 1
        prefix = f"{LimitReason.KEEP_OUT}:"
        if any(reason.startswith(prefix) for reason in limit_reasons):
            self.limiter_keep_out_ticks += 1


def _sources(frame: InputFrame) -> SourcesMessage:
    body, joystick = frame.body, frame.joystick
    return construct(
        SourcesMessage,
        body=construct(
            SourceMessage,
            state=frame.body_state,  # usable now: never "fresh" while the adapter reports a problem
            age_s=body.age_s,
            frame_number=body.frame_number,
            dropped=int(sum(body.dropped.values())) + frame.body_adapter_dropped,
            health=frame.body_health,
            last_drop_reason=frame.body_last_drop_reason,
        ),
        joystick=construct(
            SourceMessage,
            state=joystick.state,
            age_s=joystick.age_s,
            frame_number=None,
            dropped=int(sum(joystick.dropped.values())) + frame.joystick_adapter_dropped,
            health=joystick.health,
            last_drop_reason=frame.joystick_last_drop_reason,
        ),
    )


def build_state(
    now_s: float,
    seq: int,
    mode: ControlMode,
    summary: TickSummary,
    frame: InputFrame,
    link_output: LinkOutput,
    effector_position: np.ndarray,
    joint_positions: np.ndarray,
    command: np.ndarray,
    target: TargetMessage | None,
    keep_out: KeepOutView | None = None,
    keep_out_tally: KeepOutTally | None = None,
    attach: AttachMessage | None = None,
    orientation: OrientationView | None = None,
) -> StateMessage:
    """The state message of one tick (every number was checked finite upstream; ``keep_out``: the QP
    servo's boxes and arm points, None with the pseudo-inverse, with ``keep_out_tally``'s counts)."""
    body_sample = frame.body_sample
    body = None
    if body_sample is not None and frame.body_pose_in_world is not None:
        q = body_sample.quat_xyzw
        body = construct(
            PoseMessage,
            position=vec3(body_sample.position_in_world),
            quat_xyzw=tuple(np.asarray(q, dtype=np.float64).tolist()),
        )
    # A singular Jacobian has an infinite condition number, which JSON cannot carry: cap it.
    condition = min(summary.condition_number, 1e12) if not math.isnan(summary.condition_number) else 1e12
    reasons = list(summary.reasons)
    link = _shown3(link_output.link_in_body, reasons, "link_in_body")
    joystick = _shown3(link_output.joystick_velocity_in_world, reasons, "joystick_velocity_in_world")
    desired = _shown3(link_output.desired_position_in_world, reasons, "desired_position_in_world")
    effector = _shown3(effector_position, reasons, "effector_position_in_world")
    joints = _shown(joint_positions, reasons, "joint_positions")
    sent = _shown(command, reasons, "joint_velocity_command")
    # construct: every field is built here from checked numbers; validation would only cost time.
    return construct(
        StateMessage,
        schema_version=SCHEMA_VERSION,
        t=now_s,
        seq=seq,
        mode=mode,
        status=summary.status,
        reasons=tuple(reasons),
        stop_reason=summary.stop_reason,
        sources=_sources(frame),
        condition_number=float(condition),
        body_pose_in_world=body,
        link_in_body=link,
        joystick_velocity_in_world=joystick,
        desired_position_in_world=desired,
        effector_position_in_world=effector,
        joint_positions=joints,
        joint_velocity_command=sent,
        target=target,
        bubble=None if link_output.bubble is None else _bubble(link_output.bubble),
        orientation=None if orientation is None else _orientation(orientation, reasons),
        attach=attach,
        keep_out=None if keep_out is None else _keep_out(keep_out, reasons, keep_out_tally or KeepOutTally()),
    )


def attach_message(attached: bool, pointer: Pointer, gesture: GestureView) -> AttachMessage:
    """The state's ``attach`` field: the link's attachment and this tick's gesture."""
    angle = gesture.angle_rad
    if gesture == NO_GESTURE:
        # No ray (always so with the default pointer, none): one of six messages, each built once
        # (messages are frozen), not one a tick.
        key = (attached, pointer)
        message = _no_ray_messages.get(key)
        if message is None:
            message = _no_ray_messages[key] = construct(
                AttachMessage,
                attached=attached,
                pointer=pointer,
                on_effector=False,
                progress=0.0,
                angle_deg=None,
            )
        return message
    return construct(
        AttachMessage,
        attached=attached,
        pointer=pointer,
        on_effector=gesture.on_effector,
        progress=gesture.progress,
        angle_deg=None if angle is None else math.degrees(angle),
    )


_no_ray_messages: dict[tuple[bool, str], AttachMessage] = {}


def _orientation(view: OrientationView, reasons: list[str]) -> OrientationMessage:
    quat = _shown(matrix_to_quat(view.desired_rotation_in_world), reasons, "desired_quat_xyzw")
    omega = _shown3(view.angular_velocity_in_world, reasons, "angular_velocity_in_world")
    return construct(
        OrientationMessage,
        source=view.source,
        desired_quat_xyzw=quat,
        angular_velocity_in_world=omega,
        lead_limited=view.lead_limited,
    )


def _bubble(bubble: BubbleState) -> BubbleMessage:
    return construct(
        BubbleMessage,
        turn_deg=math.degrees(bubble.turn_rad),
        displacement_m=bubble.displacement_m,
        zone_deg=math.degrees(bubble.zone_rad),
        zone_m=bubble.zone_m,
        past_zone=bubble.past_zone,
    )
