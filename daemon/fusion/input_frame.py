"""One consistent snapshot of every input per tick: the seam through which all inputs reach the loop.

:class:`LiveInputs` reads the configured sources once per tick and passes each through its guard
(``daemon.safety.input_guard``: validation, sign continuity, jump rejection, re-acquisition, and
freshness with ages on the daemon clock, from receipt). A recording can stand in for it: anything
with a ``read(now_s) -> InputFrame`` method (and the two ``require_*`` hooks) will do.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from adapters.base import BodyPoseSource, JoystickSource, PoseSample
from daemon.config.models import JoystickMappingConfig
from daemon.config.safety import AgeLimits, SafetyConfig
from daemon.fusion.joystick_mapping import joystick_velocity_in_world
from daemon.geometry.rotations import RigidPose, Vec3
from daemon.safety.input_guard import (
    BodyGuardResult,
    BodySampleGuard,
    JoystickGuardResult,
    JoystickSampleGuard,
)

_JOYSTICK_REASONS = {"decelerate": "joystick_stale", "zero": "joystick_stale", "lost": "joystick_lost"}


@dataclass(frozen=True, slots=True)
class InputFrame:
    """What the control law may use this tick.

    Attributes:
        t_s: daemon time of the snapshot [s].
        body: the body guard's verdict (state, age, frame number, counters).
        joystick: the joystick guard's verdict.
        body_pose_in_world: T_{W -> E_H}, None unless the body source is fresh or decelerating.
        joystick_velocity_in_world: v_J in W after deadband and gain [m/s] (zero unless usable).
        body_health: the body adapter's own problem report (``relocalized``, ...), None if none.
        body_adapter_dropped / joystick_adapter_dropped: messages the adapters themselves dropped so
            far (malformed packets and payloads), beside the guards' own rejections.
    """

    t_s: float
    body: BodyGuardResult
    joystick: JoystickGuardResult
    body_pose_in_world: RigidPose | None
    joystick_velocity_in_world: Vec3
    body_health: str | None = None
    body_adapter_dropped: int = 0
    joystick_adapter_dropped: int = 0

    @property
    def body_sample(self) -> PoseSample | None:
        return self.body.sample

    @property
    def buttons(self) -> tuple[bool, ...]:
        return self.joystick.buttons

    @property
    def body_problem(self) -> str | None:
        """Why the body source is not fully usable now: the adapter's own report (``body_occluded``)
        or the guard's verdict (``body_stale``, ``body_lost``, ``body_acquiring``, ``body_missing``);
        None while it is fresh and healthy."""
        if self.body_health is not None:
            return f"body_{self.body_health}"
        state = self.body.state
        if state == "fresh":
            return None
        return "body_stale" if state in ("decelerate", "zero") else f"body_{state}"

    @property
    def reasons(self) -> tuple[str, ...]:
        """Machine-readable reasons why an input is not usable now (``body_stale``, ...)."""
        reasons: list[str] = []
        if self.body_problem is not None:
            reasons.append(self.body_problem)
        joystick = self.joystick
        if joystick.state == "unhealthy":
            reasons.append(f"joystick_{joystick.health}")
        elif joystick.state in _JOYSTICK_REASONS:
            reasons.append(_JOYSTICK_REASONS[joystick.state])
        elif joystick.needs_rest and not joystick.raw_at_rest:
            reasons.append("joystick_needs_rest")
        return tuple(reasons)


class InputReader(Protocol):
    """The seam: live sources, or a recording replayed."""

    def read(self, now_s: float) -> InputFrame: ...

    def require_joystick_rest(self) -> None:
        """Joystick motion counts again only after the device has been at rest (after a stop)."""
        ...

    def forget_body(self) -> None:
        """The body source must be re-acquired before it is used again (after tracking loss)."""
        ...


def _health_text(health: object) -> str | None:
    """An adapter's health report as a short printable word for the state message (never trusted
    to be one: a report that could not be encoded would cost the state)."""
    if health is None:
        return None
    text = "".join(c if c.isprintable() and c.isascii() else "?" for c in str(health))
    return text[:64] or "unknown"


def _adapter_dropped(source: object) -> int:
    """The adapter's own drop counter (``dropped``), 0 for an adapter without one."""
    try:
        return max(0, int(getattr(source, "dropped", 0)))
    except (TypeError, ValueError):
        return 0


class LiveInputs:
    """Reads the live body and joystick sources once per tick, through their guards.

    Args:
        body: the body pose source.
        joystick: the joystick source.
        mapping: deflection to world velocity.
        body_age_limits / joystick_age_limits: the sources' age limits [s].
        safety: validation thresholds (quaternion tolerance, jumps, re-acquisition).
    """

    def __init__(
        self,
        body: BodyPoseSource,
        joystick: JoystickSource,
        mapping: JoystickMappingConfig,
        body_age_limits: AgeLimits,
        joystick_age_limits: AgeLimits,
        safety: SafetyConfig,
    ) -> None:
        self.body = body
        self.joystick = joystick
        self.mapping = mapping
        self.body_guard = BodySampleGuard(safety, body_age_limits)
        self.joystick_guard = JoystickSampleGuard(safety, joystick_age_limits, mapping.deadband)

    def require_joystick_rest(self) -> None:
        self.joystick_guard.require_rest()

    def forget_body(self) -> None:
        self.body_guard.reset()

    def read(self, now_s: float) -> InputFrame:
        # While the adapter reports a problem (occluded, re-localised, ...) its poses are not used:
        # the age of the last good one grows, and the safety gate stops by that age (or at once for
        # a problem that makes the poses wrong). A stop latches, and re-arming re-acquires the source.
        body_health = _health_text(self.body.health(now_s))
        body = self.body_guard.update(self.body.latest(now_s), now_s)
        body_pose: RigidPose | None = None
        if body.sample is not None and body_health is None:
            body_pose = RigidPose.from_position_quat(body.sample.position_in_world, body.sample.quat_xyzw)

        joystick = self.joystick_guard.update(self.joystick.latest(now_s), self.joystick.health(now_s), now_s)
        velocity = (
            joystick_velocity_in_world(joystick.deflection, self.mapping)
            if np.any(joystick.deflection)
            else np.zeros(3)
        )
        return InputFrame(
            now_s,
            body,
            joystick,
            body_pose,
            velocity,
            body_health,
            _adapter_dropped(self.body),
            _adapter_dropped(self.joystick),
        )
