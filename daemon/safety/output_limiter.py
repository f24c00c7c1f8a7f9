"""The output limiter: the last stage before any command reaches a robot adapter.

Whatever happens upstream (an IK blow-up, a dt glitch, a NaN), the command that leaves this module is
finite, under every joint, Cartesian and angular speed cap at the current Jacobian, and changes by at most
one acceleration step per tick. The stages run in this order, each a small pure function:

0. sanitise: a non-finite raw command becomes zero (``command_non_finite``); ``stopping`` makes it zero; a
   huge finite one is scaled down to the joint caps first, so no later stage overflows. Untrusted state
   (non-finite joints, Jacobian or position) gives exactly zero.
1. joint-limit margins, ``max(margin, w^2 / 2a + w * tick)``, ``w`` the speed one tick ahead (the braking
   distance at the stop deceleration, grown by the tick the limiter sees late): a joint inside it may not be
   commanded toward its limit, and one already moving toward it is braked on its own at the stop
   deceleration (a uniform ramp could brake it arbitrarily slowly while other joints change more).
2. workspace and keep-out boxes (:mod:`daemon.safety.workspace`).
3. singularity scaling (:mod:`daemon.safety.singularity`).
4. speed caps, by one uniform factor (the direction is kept).
5. acceleration: one uniform step toward the target, at most ``a * dt`` on any joint, so the effector path
   stays straight; the joints braking at a limit step on their own.
6. final guard: the caps again at the current Jacobian (the previous command may exceed a cap under the
   new Jacobian, and the ramp starts from it), by one uniform factor <= 1; then a last finiteness check.

What holds for the output ``out`` of a finite, trusted tick, with ``h = clamp(dt, 0, max_dt)`` and
``A = max(joint_acceleration, stop_deceleration)``: ``out = g * r`` for one ``g`` in [0, 1] (1 unless the
reason ``output_rescaled`` is given) and an ``r`` with ``|r_i - previous_i| <= A * h`` on every joint
(``joint_acceleration * h`` when neither stopping nor braking at a joint limit). A stop therefore reaches
exactly zero after ``ceil(max|previous| / (stop_deceleration * h))`` ticks at most.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from daemon.config.models import Config
from daemon.safety.singularity import condition_number, limit_singularity
from daemon.safety.workspace import Box, limit_boundaries
from daemon.servo.resolved_rate import FloatArray
from daemon.servo.robot_model import RobotModel

BoolArray = NDArray[np.bool_]

__all__ = [
    "Box",
    "JointLimitResult",
    "LimitedCommand",
    "OutputLimits",
    "SanitizedTarget",
    "clamped_dt_s",
    "joint_limit_margins_rad",
    "limit_command",
    "limit_joint_margins",
    "limit_rate",
    "sanitize_target",
    "speed_cap_scale",
]


# Relative excess over a cap the final guard lets pass (rounding, not speed): 1e-12 of 0.5 rad/s.
GUARD_SLACK = 1e-12


def _frozen(values: object) -> FloatArray:
    array = np.array(values, dtype=np.float64).reshape(-1)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class OutputLimits:
    """Every number the limiter needs, validated once.

    Attributes:
        joint_speed_rad_s: per-joint cap, the model's limits and the configured cap [rad/s], shape (n,).
        cartesian_speed_m_s: cap on the effector's linear speed [m/s].
        angular_speed_rad_s: cap on the effector's angular speed [rad/s].
        joint_acceleration_rad_s2: largest change of a joint command while running [rad/s^2].
        stop_deceleration_rad_s2: the same during a controlled stop or a joint-limit brake [rad/s^2].
        lower_limits_rad / upper_limits_rad: joint position limits, +-inf for continuous joints [rad].
        joint_limit_margin_rad: the smallest joint-limit margin (at rest) [rad].
        singularity_scale_from / singularity_halt_at / singularity_leaving_multiplier: the singularity rule.
        workspace: the box the effector stays in (W).
        keep_out: boxes the effector never enters (W).
        max_dt_s: the acceleration limit clamps dt to [0, max_dt_s] [s]; also the reaction time of
            the joint-limit and boundary bands.
    """

    joint_speed_rad_s: FloatArray
    cartesian_speed_m_s: float
    angular_speed_rad_s: float
    joint_acceleration_rad_s2: float
    stop_deceleration_rad_s2: float
    lower_limits_rad: FloatArray
    upper_limits_rad: FloatArray
    joint_limit_margin_rad: float
    singularity_scale_from: float
    singularity_halt_at: float
    singularity_leaving_multiplier: float
    workspace: Box
    keep_out: tuple[Box, ...]
    max_dt_s: float

    def __post_init__(self) -> None:
        for name in ("joint_speed_rad_s", "lower_limits_rad", "upper_limits_rad"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        n = self.joint_speed_rad_s.size
        if n == 0:
            raise ValueError("the limits need at least one joint")
        if self.lower_limits_rad.size != n or self.upper_limits_rad.size != n:
            raise ValueError("joint speed caps and joint limits must have one value per joint")
        if not np.all(np.isfinite(self.joint_speed_rad_s) & (self.joint_speed_rad_s > 0.0)):
            raise ValueError(f"joint_speed_rad_s {self.joint_speed_rad_s.tolist()} must be finite and > 0")
        positive = (
            "cartesian_speed_m_s", "angular_speed_rad_s", "joint_acceleration_rad_s2",
            "stop_deceleration_rad_s2", "joint_limit_margin_rad", "max_dt_s",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} {value} must be finite and > 0")
        if not 1.0 < self.singularity_scale_from < self.singularity_halt_at < math.inf:
            raise ValueError("1 < singularity_scale_from < singularity_halt_at must hold")
        if not 1.0 <= self.singularity_leaving_multiplier < math.inf:
            raise ValueError("singularity_leaving_multiplier must be >= 1")

    @property
    def joint_count(self) -> int:
        return int(self.joint_speed_rad_s.size)

    @classmethod
    def from_config(cls, config: Config, model: RobotModel) -> OutputLimits:
        """The limits of ``config`` for ``model``; the joint caps never exceed the model's limits."""
        control = config.control
        safety = config.safety
        return cls(
            joint_speed_rad_s=np.minimum(model.velocity_limits_rad_s, control.joint_speed_limit_rad_s),
            cartesian_speed_m_s=control.cartesian_speed_limit_m_s,
            angular_speed_rad_s=control.angular_speed_limit_rad_s,
            joint_acceleration_rad_s2=safety.joint_acceleration_limit_rad_s2,
            stop_deceleration_rad_s2=safety.stop_deceleration_rad_s2,
            lower_limits_rad=model.lower_limits_rad,
            upper_limits_rad=model.upper_limits_rad,
            joint_limit_margin_rad=control.joint_limit_margin_rad,
            singularity_scale_from=safety.singularity_scale_from,
            singularity_halt_at=safety.singularity_halt_at,
            singularity_leaving_multiplier=safety.singularity_leaving_multiplier,
            workspace=Box.from_config(safety.workspace_box_in_world),
            keep_out=tuple(Box.from_config(box) for box in safety.keep_out_boxes_in_world),
            # Two nominal ticks: one late tick is tolerated, a longer gap never becomes a big step.
            max_dt_s=2.0 / config.loop.rate_hz,
        )


class LimitedCommand(NamedTuple):
    """Attributes:
    joint_velocities_rad_s: the command to send [rad/s], always finite.
    reasons: every stage that acted, in order (status codes).
    non_finite: True when a non-finite value was met (raw command, previous command, state or
        output): the caller faults.
    condition_number: of the current Jacobian; ``inf`` when it is singular or not trusted.
    """

    joint_velocities_rad_s: FloatArray
    reasons: tuple[str, ...]
    non_finite: bool
    condition_number: float


class SanitizedTarget(NamedTuple):
    target_rad_s: FloatArray
    reasons: tuple[str, ...]
    non_finite: bool


def sanitize_target(raw_rad_s: FloatArray, stopping: bool, joint_speed_rad_s: FloatArray) -> SanitizedTarget:
    """Stage 0: zero for a non-finite raw command or a stop; a finite one scaled into the joint caps.

    The early uniform scaling changes nothing the later caps would not (they scale uniformly too), but keeps
    a 1e300 from overflowing the Jacobian products of the next stages.
    """
    zeros = np.zeros_like(joint_speed_rad_s)
    if not np.isfinite(raw_rad_s).all():
        return SanitizedTarget(zeros, ("command_non_finite",), True)
    if stopping:
        return SanitizedTarget(zeros, (), False)
    largest = float(np.abs(raw_rad_s).max())
    if largest == 0.0:
        return SanitizedTarget(zeros, (), False)
    # Divide by the largest value first: |raw| / cap itself overflows for raw near 1.8e308.
    unit = raw_rad_s / largest
    worst_per_unit = float((np.abs(unit) / joint_speed_rad_s).max())
    if largest * worst_per_unit > 1.0:
        return SanitizedTarget(unit / worst_per_unit, ("joint_speed_capped",), False)
    return SanitizedTarget(np.array(raw_rad_s, dtype=np.float64), (), False)


def joint_limit_margins_rad(
    previous_rad_s: FloatArray,
    base_margin_rad: float,
    stop_deceleration_rad_s2: float,
    largest_acceleration_rad_s2: float,
    tick_s: float,
) -> FloatArray:
    """Stage 1 margins: ``max(base, w^2 / (2 a) + w * tick)`` with ``w = |v| + A * tick``, per joint [rad].

    The limiter sees a joint one tick late: a joint just outside its margin may still speed up by one
    step (``A * tick``, A the largest acceleration of any stage) and travel for one tick before the brake
    acts, which then needs ``w^2 / 2a`` at the stop deceleration ``a``. With this margin a joint starting
    inside its limits never passes them (tested), as long as the real tick is no longer than ``tick``.
    """
    reachable = np.abs(previous_rad_s) + largest_acceleration_rad_s2 * tick_s
    braking = reachable * reachable / (2.0 * stop_deceleration_rad_s2) + reachable * tick_s
    return np.maximum(base_margin_rad, braking)


class JointLimitResult(NamedTuple):
    """Attributes:
    target_rad_s: the target with motion toward a near limit removed [rad/s].
    inside_margin: joints inside their margin (the boundary stage may not move them).
    braking: joints inside their margin whose current command moves them toward the limit: the
        rate limiter brakes them on their own.
    reasons: ``joint_limit:<i>`` (joints numbered from 1) for every joint in either case.
    """

    target_rad_s: FloatArray
    inside_margin: BoolArray
    braking: BoolArray
    reasons: tuple[str, ...]


def limit_joint_margins(
    target_rad_s: FloatArray,
    previous_rad_s: FloatArray,
    joint_positions_rad: FloatArray,
    lower_limits_rad: FloatArray,
    upper_limits_rad: FloatArray,
    margins_rad: FloatArray,
) -> JointLimitResult:
    """Stage 1: a joint inside its margin gets no target toward the limit; motion away stays allowed.

    Continuous joints (infinite limits) are never inside a margin.
    """
    near_lower = joint_positions_rad <= lower_limits_rad + margins_rad
    near_upper = joint_positions_rad >= upper_limits_rad - margins_rad
    blocked = (near_lower & (target_rad_s < 0.0)) | (near_upper & (target_rad_s > 0.0))
    braking = (near_lower & (previous_rad_s < 0.0)) | (near_upper & (previous_rad_s > 0.0))
    target = np.where(blocked, 0.0, target_rad_s)
    acting = np.flatnonzero(blocked | braking)
    reasons = tuple(f"joint_limit:{i + 1}" for i in acting.tolist())
    return JointLimitResult(target, near_lower | near_upper, braking, reasons)


def speed_cap_scale(
    joint_velocities_rad_s: FloatArray, jacobian: FloatArray, limits: OutputLimits
) -> tuple[float, tuple[str, ...]]:
    """Stages 4 and 6: the largest factor in (0, 1] that brings every speed under its cap, and the caps hit.

    A non-finite speed gives 0 (the caller's finiteness check follows).
    """
    joint_ratio = float((np.abs(joint_velocities_rad_s) / limits.joint_speed_rad_s).max())
    twist = jacobian @ joint_velocities_rad_s
    linear = math.sqrt(float(twist[0] ** 2 + twist[1] ** 2 + twist[2] ** 2))
    angular = math.sqrt(float(twist[3] ** 2 + twist[4] ** 2 + twist[5] ** 2))
    ratios = (
        (joint_ratio, "joint_speed_capped"),
        (linear / limits.cartesian_speed_m_s, "cartesian_speed_capped"),
        (angular / limits.angular_speed_rad_s, "angular_speed_capped"),
    )
    if not all(math.isfinite(ratio) for ratio, _ in ratios):  # max() would hide a NaN behind a number
        return 0.0, tuple(reason for ratio, reason in ratios if not ratio <= 1.0)
    worst = max(ratio for ratio, _ in ratios)
    if worst <= 1.0:
        return 1.0, ()
    return 1.0 / worst, tuple(reason for ratio, reason in ratios if ratio > 1.0)


def clamped_dt_s(dt_s: float, max_dt_s: float) -> float:
    """``dt`` clamped to [0, max_dt]; NaN gives 0 (no step), +inf gives max_dt [s]."""
    if not dt_s > 0.0:  # also NaN
        return 0.0
    return min(dt_s, max_dt_s)


def ramp_down(previous_rad_s: FloatArray, dt_s: float, limits: OutputLimits) -> FloatArray:
    """One tick of a controlled stop in joint space alone, for when nothing else can be trusted (the
    Jacobian or the effector pose is non-finite): the previous command scaled down uniformly by at
    most ``stop_deceleration * dt`` on its fastest joint, so the motion keeps its direction and no
    joint speed grows. Zeros if the previous command is itself non-finite.
    """
    previous = np.asarray(previous_rad_s, dtype=np.float64)
    if not np.all(np.isfinite(previous)):
        return np.zeros(previous.shape)
    peak = float(np.max(np.abs(previous))) if previous.size else 0.0
    if peak == 0.0:
        return np.zeros(previous.shape)
    step = limits.stop_deceleration_rad_s2 * clamped_dt_s(dt_s, limits.max_dt_s)
    scale = max(0.0, 1.0 - step / peak)
    return np.asarray(previous * scale if scale > 0.0 else np.zeros(previous.shape), dtype=np.float64)


def limit_rate(
    target_rad_s: FloatArray,
    previous_rad_s: FloatArray,
    step_s: float,
    acceleration_rad_s2: float,
    braking: BoolArray,
    brake_deceleration_rad_s2: float,
) -> tuple[FloatArray, bool]:
    """Stage 5: one step from ``previous`` toward ``target``.

    The joints not ``braking`` move by one uniform fraction ``min(1, a h / max|delta|)`` of their delta (the
    effector path stays straight); the ``braking`` ones each move by at most ``brake_deceleration * h``.

    Returns:
        The command [rad/s] and whether the limit acted (the target was not reached).
    """
    delta = target_rad_s - previous_rad_s
    free = ~braking
    free_delta = np.where(free, delta, 0.0)
    largest = float(np.abs(free_delta).max())
    reach = acceleration_rad_s2 * step_s
    limited = largest > reach
    if limited:
        out = previous_rad_s + (reach / largest) * free_delta
    else:
        # Reached: exactly the target (previous + (target - previous) may differ from it by an ulp).
        out = np.where(free, target_rad_s, previous_rad_s)
    if braking.any():
        brake_reach = brake_deceleration_rad_s2 * step_s
        brake_delta = np.clip(delta, -brake_reach, brake_reach)
        limited = limited or bool((np.abs(delta[braking]) > brake_reach).any())
        braked = np.where(np.abs(delta) > brake_reach, previous_rad_s + brake_delta, target_rad_s)
        out = np.where(braking, braked, out)
    return out, limited


def _zero_command(joint_count: int, reasons: tuple[str, ...], condition: float = math.inf) -> LimitedCommand:
    return LimitedCommand(np.zeros(joint_count), reasons, True, condition)


def limit_command(
    raw_rad_s: FloatArray,
    previous_rad_s: FloatArray,
    dt_s: float,
    joint_positions_rad: FloatArray,
    jacobian: FloatArray,
    effector_position_in_world: FloatArray,
    stopping: bool,
    limits: OutputLimits,
    jacobian_at: Callable[[FloatArray], FloatArray],
) -> LimitedCommand:
    """Limit one command; see the module docstring for the stages and what the output guarantees.

    Args:
        raw_rad_s: the servo's command [rad/s], shape (n,); any values.
        previous_rad_s: the command sent last tick [rad/s] (non-finite values count as zero).
        dt_s: time since the last tick [s]; clamped to [0, max_dt_s].
        joint_positions_rad: measured joints [rad].
        jacobian: 6 x n at ``joint_positions_rad``, linear rows first, in W.
        effector_position_in_world: effector position in W [m].
        stopping: a controlled stop: the target is zero and the ramp uses the stop deceleration.
        limits: the validated limits.
        jacobian_at: the Jacobian at other joints (the singularity probe).

    Raises:
        ValueError: on arrays of the wrong shape (a programming error, not a runtime condition).
    """
    n = limits.joint_count
    raw = np.asarray(raw_rad_s, dtype=np.float64)
    previous = np.asarray(previous_rad_s, dtype=np.float64)
    positions = np.asarray(joint_positions_rad, dtype=np.float64)
    jacobian = np.asarray(jacobian, dtype=np.float64)
    position = np.asarray(effector_position_in_world, dtype=np.float64)
    if raw.shape != (n,) or previous.shape != (n,) or positions.shape != (n,):
        raise ValueError(f"expected {n} joint values, got {raw.shape}, {previous.shape}, {positions.shape}")
    if jacobian.shape != (6, n) or position.shape != (3,):
        raise ValueError(
            f"expected a 6 x {n} Jacobian and a 3-vector, not {jacobian.shape}, {position.shape}"
        )
    trusted = np.isfinite(positions).all() and np.isfinite(jacobian).all() and np.isfinite(position).all()
    if not trusted:
        return _zero_command(n, ("state_non_finite",))

    reasons: list[str] = []
    non_finite = False
    if not np.isfinite(previous).all():
        previous = np.where(np.isfinite(previous), previous, 0.0)
        reasons.append("previous_non_finite")
        non_finite = True
    # The command actually sent this tick is capped (stage 6), so the bands below are computed from the
    # previous command within the joint caps: an oversized one lasts at most until the guard.
    previous_capped = np.clip(previous, -limits.joint_speed_rad_s, limits.joint_speed_rad_s)
    step_s = clamped_dt_s(float(dt_s), limits.max_dt_s)
    ramp_acceleration = limits.stop_deceleration_rad_s2 if stopping else limits.joint_acceleration_rad_s2

    # 0. sanitise
    sanitized = sanitize_target(raw, stopping, limits.joint_speed_rad_s)
    target = sanitized.target_rad_s
    reasons.extend(sanitized.reasons)
    non_finite = non_finite or sanitized.non_finite

    # 1. joint-limit margins
    margins = joint_limit_margins_rad(
        previous_capped,
        limits.joint_limit_margin_rad,
        limits.stop_deceleration_rad_s2,
        max(limits.joint_acceleration_rad_s2, limits.stop_deceleration_rad_s2),
        limits.max_dt_s,
    )
    joint_limited = limit_joint_margins(
        target, previous_capped, positions, limits.lower_limits_rad, limits.upper_limits_rad, margins
    )
    target = joint_limited.target_rad_s
    reasons.extend(joint_limited.reasons)

    # 2. workspace and keep-out boxes
    if target.any():
        bounded = limit_boundaries(
            target, previous_capped, jacobian, position, limits.workspace, limits.keep_out,
            joint_limited.inside_margin, ramp_acceleration, limits.max_dt_s,
        )  # fmt: skip
        target = bounded.joint_velocities_rad_s
        reasons.extend(bounded.reasons)

    # 3. singularity
    condition = condition_number(jacobian)
    singular = limit_singularity(
        target, positions, condition, jacobian_at, limits.singularity_scale_from,
        limits.singularity_halt_at, limits.singularity_leaving_multiplier,
    )  # fmt: skip
    target = singular.joint_velocities_rad_s
    reasons.extend(singular.reasons)

    # 4. speed caps
    scale, capped = speed_cap_scale(target, jacobian, limits)
    if scale < 1.0:
        target = target * scale
        reasons.extend(reason for reason in capped if reason not in reasons)

    # 5. acceleration
    out, rate_limited = limit_rate(
        target, previous, step_s, ramp_acceleration, joint_limited.braking, limits.stop_deceleration_rad_s2
    )
    if rate_limited:
        reasons.append("stop_ramp" if stopping else "acceleration_limited")

    # 6. final guard
    guard, _ = speed_cap_scale(out, jacobian, limits)
    # A command that stage 4 put exactly on a cap may read a rounding error above it: not a rescale.
    if guard < 1.0 - GUARD_SLACK:
        out = out * guard
        reasons.append("output_rescaled")
    if not np.isfinite(out).all():
        return _zero_command(n, (*reasons, "output_non_finite"), condition)
    return LimitedCommand(out, tuple(reasons), non_finite, condition)
