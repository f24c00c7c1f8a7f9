"""One consistent snapshot of every input per tick: the seam through which all inputs reach the loop.

:class:`LiveInputs` reads the configured sources once per tick and applies the freshness rule
(ages on the daemon clock, from receipt). A recording can stand in for it: anything with a
``read(now_s) -> InputFrame`` method will do.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from adapters.base import BodyPoseSource, JoystickSource, PoseSample
from daemon.config.models import JoystickMappingConfig
from daemon.fusion.joystick_mapping import joystick_velocity_in_world
from daemon.geometry.rotations import RigidPose, Vec3


@dataclass(frozen=True, slots=True)
class InputFrame:
    """What the control law may use this tick.

    Attributes:
        t_s: daemon time of the snapshot [s].
        body_pose_in_world: T_{W -> E_H}, None when absent or stale.
        body_sample: the raw sample behind it (stamps, frame number), None likewise.
        joystick_velocity_in_world: v_J in W after deadband and gain [m/s] (zero when stale).
        buttons: joystick buttons, device order.
        reasons: machine-readable reasons why an input is not usable (``body_stale``, ...).
    """

    t_s: float
    body_pose_in_world: RigidPose | None
    body_sample: PoseSample | None
    joystick_velocity_in_world: Vec3
    buttons: tuple[bool, ...] = ()
    reasons: tuple[str, ...] = field(default=())


class InputReader(Protocol):
    """The seam: live sources, or a recording replayed."""

    def read(self, now_s: float) -> InputFrame: ...


class LiveInputs:
    """Reads the live body and joystick sources once per tick.

    Args:
        body: the body pose source.
        joystick: the joystick source.
        mapping: deflection to world velocity.
        body_timeout_s: a body sample older than this is not used [s].
        joystick_timeout_s: a joystick value older than this counts as zero, unless it was zero [s].
    """

    def __init__(
        self,
        body: BodyPoseSource,
        joystick: JoystickSource,
        mapping: JoystickMappingConfig,
        body_timeout_s: float,
        joystick_timeout_s: float,
    ) -> None:
        self.body = body
        self.joystick = joystick
        self.mapping = mapping
        self.body_timeout_s = body_timeout_s
        self.joystick_timeout_s = joystick_timeout_s

    def read(self, now_s: float) -> InputFrame:
        reasons: list[str] = []
        body_sample = self.body.latest(now_s)
        body_pose: RigidPose | None = None
        if body_sample is None:
            reasons.append("body_missing")
        elif now_s - body_sample.receive_time_s > self.body_timeout_s:
            reasons.append("body_stale")
            body_sample = None
        else:
            body_pose = RigidPose.from_position_quat(body_sample.position_in_world, body_sample.quat_xyzw)

        velocity = np.zeros(3)
        buttons: tuple[bool, ...] = ()
        joystick_sample = self.joystick.latest(now_s)
        if joystick_sample is not None:
            buttons = joystick_sample.buttons
            at_rest = not np.any(joystick_sample.deflection)
            # A device at rest is silent; only a non-zero value needs to be fresh.
            if at_rest or now_s - joystick_sample.receive_time_s <= self.joystick_timeout_s:
                velocity = joystick_velocity_in_world(joystick_sample.deflection, self.mapping)
            else:
                reasons.append("joystick_stale")
        return InputFrame(now_s, body_pose, body_sample, velocity, buttons, tuple(reasons))
