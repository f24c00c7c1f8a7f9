"""One consistent snapshot of every input per tick: the seam through which all inputs reach the loop.

:class:`LiveInputs` reads the configured sources once per tick and passes each through its guard
(``daemon.sense.input_guard``: validation, sign continuity, jump rejection, re-acquisition, and
freshness with ages on the daemon clock, from receipt). A recording can stand in for it: anything
with a ``read(now_s) -> InputFrame`` method (and the two ``require_*`` hooks) will do.

A body source that reports itself unhealthy (its ``health()`` is not None: occluded, missing,
stale, re-localised, ...) ages like a silent one, whatever adapter it is: a sample read while the
report stands is consumed unused, so the last *healthy* sample's age decides the stop.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from adapters.base import BodyPoseSource, JoystickSource, PoseSample
from adapters.joystick_mapping import (
    JoystickMappingConfig,
    joystick_angular_velocity_in_world,
    joystick_velocity_from_floats,
)
from common.reasons import DropReason, Health, InputProblem, Source, health_problem
from common.rotations import RigidPose, Vec3, quat_to_matrix
from daemon.config.safety import AgeLimits, SafetyConfig
from daemon.sense.input_guard import (
    BodyGuardResult,
    BodySampleGuard,
    BodyState,
    JoystickGuardResult,
    JoystickSampleGuard,
)

_JOYSTICK_REASONS = {
    "decelerate": InputProblem.JOYSTICK_STALE,
    "zero": InputProblem.JOYSTICK_STALE,
    "lost": InputProblem.JOYSTICK_LOST,
}
_HEALTH_TEXT_LIMIT = 64  # a health report is a short word
_DROP_REASON_LIMIT = 120  # a drop reason may name the field and the problem
_BODY_PROBLEM_BY_STATE: dict[str, InputProblem | None] = {
    "fresh": None,
    "decelerate": InputProblem.BODY_STALE,
    "zero": InputProblem.BODY_STALE,
    "lost": InputProblem.BODY_LOST,
    "acquiring": InputProblem.BODY_ACQUIRING,
    "missing": InputProblem.BODY_MISSING,
}
# Texts and tuples built once per distinct value, not per tick (the state message and the gate ask
# every tick). Bounded: a health text is the adapter's, and an odd adapter could vary it forever.
_CACHE_LIMIT = 256
_body_problem_by_health: dict[str, str] = {}
_reasons_by_key: dict[tuple[object, ...], tuple[str, ...]] = {}

BodySourceState = BodyState | Literal["unhealthy"]
"""What the body source is worth now (:attr:`InputFrame.body_state`): the guard's states, and
``unhealthy`` for a source whose adapter reports a problem while its last good sample is still young."""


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
        body_last_drop_reason / joystick_last_drop_reason: why the source's most recent dropped
            message was dropped (see :class:`LastDropReason`), None while nothing was dropped.
        joystick_angular_velocity_in_world: the cap's rotations as an angular velocity in W after
            deadband and gain [rad/s]; zero unless usable and read (``control.orientation.source:
            joystick``).
    """

    t_s: float
    body: BodyGuardResult
    joystick: JoystickGuardResult
    body_pose_in_world: RigidPose | None
    joystick_velocity_in_world: Vec3
    body_health: str | None = None
    body_adapter_dropped: int = 0
    joystick_adapter_dropped: int = 0
    body_last_drop_reason: str | None = None
    joystick_last_drop_reason: str | None = None
    joystick_angular_velocity_in_world: Vec3 = field(default_factory=lambda: _NO_ANGULAR_VELOCITY)

    @property
    def body_sample(self) -> PoseSample | None:
        return self.body.sample

    @property
    def body_state(self) -> BodySourceState:
        """The body source's state as usable now (what the state message shows): the guard's state,
        except that while the adapter reports a problem the source is never ``fresh`` or
        ``decelerate`` (its pose is not used) but ``unhealthy``, until its age makes it ``zero`` or
        ``lost``. The timing of a stop stays the guard's, by age (``daemon.decide.gate``)."""
        state = self.body.state
        if self.body_health is not None and state in ("fresh", "decelerate"):
            return "unhealthy"
        return state

    @property
    def buttons(self) -> tuple[bool, ...]:
        return self.joystick.buttons

    @property
    def body_problem(self) -> str | None:
        """Why the body source is not fully usable now: the adapter's own report (``body_occluded``)
        or the guard's verdict (``body_stale``, ``body_lost``, ``body_acquiring``, ``body_missing``);
        None while it is fresh and healthy."""
        health = self.body_health
        if health is not None:
            problem = _body_problem_by_health.get(health)
            if problem is None:
                problem = health_problem(Source.BODY, health)
                if len(_body_problem_by_health) < _CACHE_LIMIT:
                    _body_problem_by_health[health] = problem
            return problem
        state = self.body.state
        if state in _BODY_PROBLEM_BY_STATE:
            return _BODY_PROBLEM_BY_STATE[state]
        return health_problem(Source.BODY, state)  # a state without its own word (none today)

    @property
    def joystick_problem(self) -> str | None:
        """Why the joystick is not usable now, in the same words everywhere (the reasons, the stop, the
        cut): the adapter's own report (``joystick_unplugged``) or the guard's verdict on a value that
        moves and has aged (``joystick_stale``, then ``joystick_lost``); None while it is usable."""
        joystick = self.joystick
        if joystick.state == "unhealthy":
            return health_problem(Source.JOYSTICK, joystick.health)
        return _JOYSTICK_REASONS.get(joystick.state)

    @property
    def reasons(self) -> tuple[str, ...]:
        """Machine-readable reasons why an input is not usable now (``body_stale``, ...)."""
        joystick = self.joystick
        key = (
            self.body_health,
            self.body.state,
            joystick.state,
            joystick.health,
            joystick.needs_rest and not joystick.raw_at_rest,
        )
        cached = _reasons_by_key.get(key)
        if cached is not None:
            return cached
        reasons: list[str] = []
        if self.body_problem is not None:
            reasons.append(self.body_problem)
        joystick_problem = self.joystick_problem
        if joystick_problem is not None:
            reasons.append(joystick_problem)
        elif joystick.needs_rest and not joystick.raw_at_rest:
            reasons.append(InputProblem.JOYSTICK_NEEDS_REST)
        result = tuple(reasons)
        if len(_reasons_by_key) < _CACHE_LIMIT:
            _reasons_by_key[key] = result
        return result


class InputReader(Protocol):
    """The seam: live sources, or a recording replayed."""

    def read(self, now_s: float) -> InputFrame: ...

    def require_joystick_rest(self) -> None:
        """Joystick motion counts again only after the device has been at rest (after a stop)."""
        ...

    def forget_body(self) -> None:
        """The body source must be re-acquired before it is used again (after tracking loss)."""
        ...

    def set_joystick_gain_m_s(self, gain_m_s: float) -> None:
        """The joystick's gain [m/s at full deflection] from the next read on (a session's choice)."""
        ...


def _pose_of(sample: PoseSample) -> RigidPose:
    """The sample's pose (``RigidPose.from_position_quat``), read-only: it is shared across ticks."""
    position = np.array(sample.position_in_world, dtype=np.float64)
    return RigidPose(_frozen(position), _frozen(quat_to_matrix(sample.quat_xyzw)))


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _frozen_zero() -> np.ndarray:
    return _frozen(np.zeros(3))


_NO_ANGULAR_VELOCITY: Vec3 = _frozen_zero()


def _health_text(
    health: object, limit: int = _HEALTH_TEXT_LIMIT, unknown: str = Health.UNKNOWN
) -> str | None:
    """An adapter's health report (or drop reason) as short printable text for the state message
    (never trusted to be one: a report that could not be encoded would cost the state)."""
    if health is None:
        return None
    text = "".join(c if c.isprintable() and c.isascii() else "?" for c in str(health))
    return text[:limit] or unknown


def adapter_dropped(source: object) -> int:
    """The adapter's own drop counter (``dropped``), 0 for an adapter without one."""
    try:
        return max(0, int(getattr(source, "dropped", 0)))
    except (TypeError, ValueError):
        return 0


def adapter_drop_reason(source: object) -> str:
    """The adapter's ``last_drop_reason`` as printable text; ``unknown`` if it gives none."""
    try:
        reason = getattr(source, "last_drop_reason", None)
        return _health_text(reason, _DROP_REASON_LIMIT, DropReason.UNKNOWN) or DropReason.UNKNOWN
    except Exception:  # a property that raises: the drop still counts, its reason is unknown
        return DropReason.UNKNOWN


class LastDropReason:
    """The most recent reason one source's message was dropped, by its adapter or by its guard.

    Whichever counted a drop more recently wins, judged once per tick by the counters: the
    adapter's ``last_drop_reason`` when its ``dropped`` counter grew, the guard's reason
    (``jump``, ``non_finite``, ...) when that reason's count grew; the guard's if both grew in the
    same tick. It stays until a later drop replaces it (an accepted sample does not clear it).
    """

    def __init__(self) -> None:
        self._adapter_count = 0
        self._guard_counts: dict[str, int] = {}
        self._guard_dropped: Mapping[str, int] | None = None
        self.reason: str | None = None

    def update(self, source: object, adapter_count: int, guard_dropped: Mapping[str, int]) -> str | None:
        """Note this tick's counters (``adapter_count``: the adapter's ``dropped``); return the most
        recent reason (None while nothing was dropped)."""
        if adapter_count > self._adapter_count:
            self.reason = adapter_drop_reason(source)
        self._adapter_count = adapter_count
        if guard_dropped is self._guard_dropped:
            return self.reason  # the guard's same snapshot: none of its counts grew
        self._guard_dropped = guard_dropped  # (kept alive here, so its identity cannot be reused)
        for key, count in guard_dropped.items():
            if count > self._guard_counts.get(key, 0):
                self.reason = key
                self._guard_counts[key] = count
        return self.reason


class LiveInputs:
    """Reads the live body and joystick sources once per tick, through their guards.

    Args:
        body: the body pose source.
        joystick: the joystick source.
        mapping: deflection to world velocity.
        body_age_limits / joystick_age_limits: the sources' age limits [s].
        safety: validation thresholds (quaternion tolerance, jumps, re-acquisition).
        joystick_gain_rad_s: the angular speed at full twist when the cap's rotations turn the
            effector (``control.orientation``'s, with ``source: joystick``) [rad/s]; None: the
            rotations are not read (every other source of the orientation).
    """

    def __init__(
        self,
        body: BodyPoseSource,
        joystick: JoystickSource,
        mapping: JoystickMappingConfig,
        body_age_limits: AgeLimits,
        joystick_age_limits: AgeLimits,
        safety: SafetyConfig,
        joystick_gain_rad_s: float | None = None,
    ) -> None:
        self.body = body
        self.joystick = joystick
        self.mapping = mapping
        self.body_guard = BodySampleGuard(safety, body_age_limits)
        self.joystick_guard = JoystickSampleGuard(
            safety, joystick_age_limits, mapping.deadband, rotations=joystick_gain_rad_s is not None
        )
        self._gain_rad_s = joystick_gain_rad_s
        self._rotation_deflection: object = None
        self._rotation_mapping: JoystickMappingConfig | None = None
        self._angular_velocity = _NO_ANGULAR_VELOCITY
        self._body_drops = LastDropReason()
        self._joystick_drops = LastDropReason()
        # The last pose and velocity built, with what they were built from: a reference sample or
        # a deflection unchanged since the last tick (the guards hand out the same objects) gives
        # the same values, so they are handed out again (read-only, so sharing them is safe).
        self._pose_sample: PoseSample | None = None
        self._pose: RigidPose | None = None
        self._velocity_deflection: object = None
        self._velocity_mapping: JoystickMappingConfig | None = None
        self._velocity = _frozen_zero()

    def require_joystick_rest(self) -> None:
        self.joystick_guard.require_rest()

    def forget_body(self) -> None:
        self.body_guard.reset()

    def set_joystick_gain_m_s(self, gain_m_s: float) -> None:
        self.mapping = self.mapping.model_copy(update={"gain_m_s": float(gain_m_s)})

    def read(self, now_s: float) -> InputFrame:
        # While the adapter reports a problem (occluded, missing, stale, re-localised, ...) a sample
        # read never reaches the guard as a new one: the age of the last healthy sample grows, as if
        # the source were silent, and the safety gate stops by that age (or at once for a problem
        # that makes the poses wrong). A stop latches, and re-arming re-acquires the source.
        # latest() before health(): a flagged sample that arrives between the two reads is not in
        # hand, and the flag read after it can only hold back the older one; read the other way
        # round, an older "healthy" would let the flagged sample in.
        body_sample = self.body.latest(now_s)
        body_health = _health_text(self.body.health(now_s))
        body = self.body_guard.update(body_sample, now_s, source_healthy=body_health is None)
        body_pose: RigidPose | None = None
        reference = body.sample
        if reference is not None and body_health is None:
            if reference is self._pose_sample and self._pose is not None:
                body_pose = self._pose
            else:
                body_pose = _pose_of(reference)
                self._pose_sample, self._pose = reference, body_pose

        joystick = self.joystick_guard.update(self.joystick.latest(now_s), self.joystick.health(now_s), now_s)
        deflection = joystick.deflection
        mapping = self.mapping
        if deflection is not self._velocity_deflection or mapping is not self._velocity_mapping:
            floats = deflection.tolist()
            self._velocity = (
                _frozen(np.array(joystick_velocity_from_floats(floats, mapping), dtype=np.float64))
                if any(floats)
                else _frozen_zero()
            )
            self._velocity_deflection, self._velocity_mapping = deflection, mapping
        velocity = self._velocity
        angular_velocity, gain_rad_s = _NO_ANGULAR_VELOCITY, self._gain_rad_s
        if gain_rad_s is not None:
            angular_velocity = self._angular_velocity_of(joystick.rotation_deflection, mapping, gain_rad_s)
        body_adapter_dropped = adapter_dropped(self.body)
        joystick_adapter_dropped = adapter_dropped(self.joystick)
        return InputFrame(
            now_s,
            body,
            joystick,
            body_pose,
            velocity,
            body_health,
            body_adapter_dropped,
            joystick_adapter_dropped,
            self._body_drops.update(self.body, body_adapter_dropped, body.dropped),
            self._joystick_drops.update(self.joystick, joystick_adapter_dropped, joystick.dropped),
            angular_velocity,
        )

    def _angular_velocity_of(
        self, rotation: np.ndarray, mapping: JoystickMappingConfig, gain_rad_s: float
    ) -> np.ndarray:
        # As the velocity: the same guard array and mapping give the same values, handed out again.
        if rotation is not self._rotation_deflection or mapping is not self._rotation_mapping:
            floats = rotation.tolist()
            self._angular_velocity = (
                _frozen(np.array(joystick_angular_velocity_in_world(floats, mapping, gain_rad_s)))
                if any(floats)
                else _NO_ANGULAR_VELOCITY
            )
            self._rotation_deflection, self._rotation_mapping = rotation, mapping
        return self._angular_velocity
