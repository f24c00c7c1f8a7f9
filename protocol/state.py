"""The ``bodylink/state`` message: what the daemon publishes every tick for the AR display and viewers.

Frames: every ``*_in_world`` field is in the common world frame W (in the loopback default W is the
robot base frame); ``link_in_body`` is in the body frame E_H. Units: metres, radians, seconds.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

SCHEMA_VERSION: Literal[1] = 1

Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PoseMessage(_Frozen):
    position: Vector3 = Field(description="origin in W [m]")
    quat_xyzw: Quaternion = Field(description="orientation in W, unit quaternion (x, y, z, w)")


class TargetMessage(_Frozen):
    index: int = Field(ge=0, description="0-based index of the target in the trial")
    position_in_world: Vector3 = Field(description="target center in W [m]")
    radius: float = Field(gt=0.0, description="tolerance sphere radius [m]")


class StateMessage(_Frozen):
    """One tick of the daemon, as the headset renders it.

    The headset draws: the desired point (light-blue sphere) at ``desired_position_in_world``, the link
    segment from ``body_pose_in_world.position`` to it, the effector (red sphere) at
    ``effector_position_in_world``, and the target sphere.
    """

    schema_version: Literal[1] = SCHEMA_VERSION
    t: float = Field(description="daemon monotonic clock [s]")
    seq: int = Field(ge=0, description="tick counter of the daemon; a gap means ticks not published or lost")
    mode: Literal["joystick", "body", "dual"]
    status: str = Field(description="what the daemon is doing: tracking, holding, done, ...")
    reasons: tuple[str, ...] = Field((), description="machine-readable reasons for a non-tracking status")
    body_pose_in_world: PoseMessage | None = Field(description="pose of E_H used this tick, null if none")
    link_in_body: Vector3 = Field(description="x_{E_H -> E*}(t): the virtual link in the body frame [m]")
    joystick_velocity_in_world: Vector3 = Field(description="joystick velocity applied this tick [m/s]")
    desired_position_in_world: Vector3 = Field(description="x_{W -> E*}(t), the desired effector point [m]")
    effector_position_in_world: Vector3 = Field(description="forward kinematics of the measured joints [m]")
    joint_positions: tuple[float, ...] = Field(description="measured joint angles, joint_1 first [rad]")
    joint_velocity_command: tuple[float, ...] = Field(description="joint velocities sent this tick [rad/s]")
    target: TargetMessage | None = Field(description="the current target, null when none is shown")


def encode_state(message: StateMessage) -> bytes:
    """JSON bytes of a state message (UTF-8)."""
    return message.model_dump_json().encode()


def decode_state(payload: bytes) -> StateMessage:
    """Parse and validate a state message; raises ``pydantic.ValidationError`` on anything malformed."""
    return StateMessage.model_validate_json(payload)
