"""The output limiter: the last stage before any command reaches a robot adapter.

Whatever happens upstream (an IK blow-up, a dt glitch, a NaN), the command that leaves this module is
finite, under every joint, Cartesian and angular speed cap at the current Jacobian, and changes by at most
one acceleration step per tick. The stages run in this order, each a small pure function (the
joint-space ones in :mod:`daemon.limit.joint_stages`):

0. sanitise: a non-finite raw command becomes zero (``command_non_finite``); ``stopping`` makes it zero; a
   huge finite one is scaled down to the joint caps first, so no later stage overflows. Untrusted state
   (non-finite joints, Jacobian or position) gives exactly zero.
1. joint-limit margins, ``max(margin, w^2 / 2a + w * tick)``, ``w`` the speed one tick ahead (the braking
   distance at the stop deceleration, grown by the tick the limiter sees late): a joint inside it may not be
   commanded toward its limit, and one already moving toward it is braked on its own at the stop
   deceleration, while stopping at the stop's own (a uniform ramp could brake it arbitrarily slowly
   while other joints change more).
2. workspace and keep-out boxes (:mod:`daemon.limit.workspace`).
3. singularity scaling (:mod:`daemon.limit.singularity`).
4. speed caps, by one uniform factor (the direction is kept).
5. acceleration: one uniform step toward the target, at most ``a * dt`` on any joint, so the effector path
   stays straight; the joints braking at a limit step on their own. While stopping, ``a`` is the stop's
   deceleration (:mod:`daemon.limit.stop_profile`): ``stop_deceleration``, or steeper, up to
   ``deadline_deceleration``, when an input's zero deadline needs it (reason ``stop_deadline``).
6. final guard: the caps again at the current Jacobian (the previous command may exceed a cap under the
   new Jacobian, and the ramp starts from it), by one uniform factor <= 1; then a last finiteness check.

What holds for the output ``out`` of a finite, trusted tick, with ``h = clamp(dt, 0, max_dt)`` and
``A = max(joint_acceleration, stop_deceleration)`` (while stopping: ``A = D``, the stop's deceleration,
``stop_deceleration <= D <= max(stop_deceleration, deadline_deceleration)``, above ``stop_deceleration``
only with the reason ``stop_deadline``): ``out = g * r`` for one ``g`` in [0, 1] (1 unless the reason
``output_rescaled`` is given) and an ``r`` with ``|r_i - previous_i| <= A * h`` on every joint
(``joint_acceleration * h`` when neither stopping nor braking at a joint limit). A stop's largest speed
falls by at least ``stop_deceleration * h`` per tick, so it reaches exactly zero after
``ceil(max|previous| / (stop_deceleration * h))`` ticks at most, and by the deadline when one is given and
``D`` could stay within the bound.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from common.arrays import FloatArray
from common.reasons import LimitReason, StopProgress
from daemon.config.models import Config
from daemon.control.allowed_space import AllowedSpace, Box
from daemon.control.resolved_rate import ServoLimits
from daemon.control.robot_model import RobotModel
from daemon.limit.joint_stages import (
    JointLimitResult,
    SanitizedTarget,
    all_finite,
    clamped_dt_s,
    joint_limit_margins_rad,
    joint_margin_stage,
    joint_margins_rad,
    limit_joint_margins,
    limit_rate,
    rate_stage,
    sanitize_target,
    sanitized,
)
from daemon.limit.singularity import finite_condition_number, limit_singularity
from daemon.limit.stop_profile import DEADLINE_DECELERATION_BOUND_RAD_S2, stop_ramp
from daemon.limit.workspace import boundary_stage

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
        deadline_deceleration_rad_s2: the steepest a stop may ramp to meet an input's zero deadline
            (fastest joint) [rad/s^2]; never less than ``stop_deceleration_rad_s2`` in effect.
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
    deadline_deceleration_rad_s2: float = DEADLINE_DECELERATION_BOUND_RAD_S2
    # Derived once (the tick works on plain floats): the caps and limits as tuples, the largest
    # acceleration of any stage.
    _joint_speed: tuple[float, ...] = field(init=False, repr=False)
    _lower_limits: tuple[float, ...] = field(init=False, repr=False)
    _upper_limits: tuple[float, ...] = field(init=False, repr=False)
    _largest_acceleration_rad_s2: float = field(init=False, repr=False)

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
            "stop_deceleration_rad_s2", "joint_limit_margin_rad", "max_dt_s", "deadline_deceleration_rad_s2",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} {value} must be finite and > 0")
        if not 1.0 < self.singularity_scale_from < self.singularity_halt_at < math.inf:
            raise ValueError("1 < singularity_scale_from < singularity_halt_at must hold")
        if not 1.0 <= self.singularity_leaving_multiplier < math.inf:
            raise ValueError("singularity_leaving_multiplier must be >= 1")
        object.__setattr__(self, "_joint_speed", tuple(self.joint_speed_rad_s.tolist()))
        object.__setattr__(self, "_lower_limits", tuple(self.lower_limits_rad.tolist()))
        object.__setattr__(self, "_upper_limits", tuple(self.upper_limits_rad.tolist()))
        largest = max(self.joint_acceleration_rad_s2, self.stop_deceleration_rad_s2)
        object.__setattr__(self, "_largest_acceleration_rad_s2", largest)

    @property
    def joint_count(self) -> int:
        return int(self.joint_speed_rad_s.size)

    @property
    def servo_limits(self) -> ServoLimits:
        """The same caps, as the servo of the control law takes them."""
        return ServoLimits(
            joint_speed_rad_s=self.joint_speed_rad_s,
            linear_speed_m_s=self.cartesian_speed_m_s,
            angular_speed_rad_s=self.angular_speed_rad_s,
            lower_limits_rad=self.lower_limits_rad,
            upper_limits_rad=self.upper_limits_rad,
            joint_limit_margin_rad=self.joint_limit_margin_rad,
        )

    @property
    def allowed_space(self) -> AllowedSpace:
        """The boxes, as the control law clamps its desired point into them."""
        return AllowedSpace(self.workspace, self.keep_out)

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


def speed_cap_scale(
    joint_velocities_rad_s: FloatArray, jacobian: FloatArray, limits: OutputLimits
) -> tuple[float, tuple[str, ...]]:
    """Stages 4 and 6: the largest factor in (0, 1] that brings every speed under its cap, and the caps hit.

    A non-finite speed gives 0 (the caller's finiteness check follows).
    """
    velocities = np.asarray(joint_velocities_rad_s, dtype=np.float64)
    return _cap_scale(velocities.tolist(), velocities, jacobian, limits)


def _norm3(x: float, y: float, z: float) -> float:
    """``sqrt(x**2 + y**2 + z**2)`` with the power numpy's scalars use (C ``pow``, not ``x * x``)."""
    try:
        return math.sqrt(x**2 + y**2 + z**2)
    except OverflowError:  # Python's float power raises where numpy's gives inf
        return math.sqrt(float(np.float64(x) ** 2 + np.float64(y) ** 2 + np.float64(z) ** 2))


def _cap_scale(
    speeds_rad_s: list[float], speeds_array: FloatArray, jacobian: FloatArray, limits: OutputLimits
) -> tuple[float, tuple[str, ...]]:
    """:func:`speed_cap_scale` of one command given both as a list and as an array (the same values)."""
    joint_ratios = [abs(v) / cap for v, cap in zip(speeds_rad_s, limits._joint_speed, strict=True)]
    joint_ratio = max(joint_ratios)
    total = sum(joint_ratios)
    if total != total:  # np.max: a NaN wins
        joint_ratio = math.nan
    twist = (jacobian @ speeds_array).tolist()
    linear_ratio = _norm3(twist[0], twist[1], twist[2]) / limits.cartesian_speed_m_s
    angular_ratio = _norm3(twist[3], twist[4], twist[5]) / limits.angular_speed_rad_s
    if not (math.isfinite(joint_ratio) and math.isfinite(linear_ratio) and math.isfinite(angular_ratio)):
        # max() would hide a NaN behind a number
        ratios = (
            (joint_ratio, LimitReason.JOINT_SPEED_CAPPED),
            (linear_ratio, LimitReason.CARTESIAN_SPEED_CAPPED),
            (angular_ratio, LimitReason.ANGULAR_SPEED_CAPPED),
        )
        return 0.0, tuple(reason for ratio, reason in ratios if not ratio <= 1.0)
    worst = max(joint_ratio, linear_ratio, angular_ratio)
    if worst <= 1.0:
        return 1.0, ()
    ratios = (
        (joint_ratio, LimitReason.JOINT_SPEED_CAPPED),
        (linear_ratio, LimitReason.CARTESIAN_SPEED_CAPPED),
        (angular_ratio, LimitReason.ANGULAR_SPEED_CAPPED),
    )
    return 1.0 / worst, tuple(reason for ratio, reason in ratios if ratio > 1.0)


def ramp_down(
    previous_rad_s: FloatArray, dt_s: float, limits: OutputLimits, stop_time_left_s: float | None = None
) -> FloatArray:
    """One tick of a controlled stop in joint space alone, for when nothing else can be trusted (the
    Jacobian or the effector pose is non-finite): the previous command scaled down uniformly by at
    most ``D * dt`` on its fastest joint (``D`` the stop's deceleration, as in :func:`limit_command`),
    so the motion keeps its direction and no joint speed grows. Zeros if the previous command is
    itself non-finite.
    """
    previous = np.asarray(previous_rad_s, dtype=np.float64)
    speeds = previous.ravel().tolist()
    if not all_finite(speeds):
        return np.zeros(previous.shape)
    # The rate stage toward a zero target, with no joint braking on its own: one uniform step.
    step_s = clamped_dt_s(dt_s, limits.max_dt_s)
    normal, bound = limits.stop_deceleration_rad_s2, limits.deadline_deceleration_rad_s2
    ramp = stop_ramp(speeds, step_s, stop_time_left_s, normal, bound)
    no_braking = [False] * len(speeds)
    out, _ = rate_stage([0.0] * len(speeds), speeds, step_s, ramp.deceleration_rad_s2, no_braking, 0.0)
    return np.array(out, dtype=np.float64).reshape(previous.shape)


def _finite_matrix(matrix: FloatArray) -> bool:
    """``np.isfinite(matrix).all()`` of a 2-D array, through its rows as lists (a tenth of the cost)."""
    return all(all_finite(row) for row in matrix.tolist())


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
    stop_time_left_s: float | None = None,
) -> LimitedCommand:
    """Limit one command; see the module docstring for the stages and what the output guarantees.

    Args:
        raw_rad_s: the servo's command [rad/s], shape (n,); any values.
        previous_rad_s: the command sent last tick [rad/s] (non-finite values count as zero).
        dt_s: time since the last tick [s]; clamped to [0, max_dt_s].
        joint_positions_rad: measured joints [rad].
        jacobian: 6 x n at ``joint_positions_rad``, linear rows first, in W.
        effector_position_in_world: effector position in W [m].
        stopping: a controlled stop: the target is zero and the ramp uses the stop's deceleration.
        limits: the validated limits.
        jacobian_at: the Jacobian at other joints (the singularity probe).
        stop_time_left_s: while stopping, the time from this tick to the zero deadline of an input
            [s] (:func:`daemon.limit.stop_profile.time_to_zero_deadline_s`); None: no deadline, the
            normal stop deceleration.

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
    joints = positions.tolist()
    if not (all_finite(joints) and _finite_matrix(jacobian) and all_finite(position.tolist())):
        return _zero_command(n, (LimitReason.STATE_NON_FINITE,))

    reasons: list[str] = []
    non_finite = False
    sent = previous.tolist()
    if not all_finite(sent):
        sent = [v if math.isfinite(v) else 0.0 for v in sent]
        reasons.append(LimitReason.PREVIOUS_NON_FINITE)
        non_finite = True
    # The command actually sent this tick is capped (stage 6), so the bands below are computed from the
    # previous command within the joint caps: an oversized one lasts at most until the guard.
    caps = limits._joint_speed
    previous_capped = []
    for v, cap in zip(sent, caps, strict=True):  # np.clip(previous, -caps, caps)
        low = v if v > -cap else -cap
        previous_capped.append(low if low < cap else cap)
    step_s = clamped_dt_s(float(dt_s), limits.max_dt_s)
    ramp_acceleration = limits.joint_acceleration_rad_s2
    brake_deceleration = limits.stop_deceleration_rad_s2
    if stopping:
        ramp = stop_ramp(
            sent, step_s, stop_time_left_s, brake_deceleration, limits.deadline_deceleration_rad_s2
        )
        # Joints braking at a limit come down at least as fast as the others (never slower than a_s).
        ramp_acceleration = brake_deceleration = ramp.deceleration_rad_s2
        if ramp.steepened:
            reasons.append(StopProgress.STOP_DEADLINE)

    # 0. sanitise
    target, sanitize_reasons, raw_non_finite = sanitized(raw.tolist(), stopping, caps)
    reasons.extend(sanitize_reasons)
    non_finite = non_finite or raw_non_finite

    # 1. joint-limit margins
    margins = joint_margins_rad(
        previous_capped,
        limits.joint_limit_margin_rad,
        limits.stop_deceleration_rad_s2,
        limits._largest_acceleration_rad_s2,
        limits.max_dt_s,
    )
    target, inside_margin, braking, joint_reasons = joint_margin_stage(
        target, previous_capped, joints, limits._lower_limits, limits._upper_limits, margins
    )
    reasons.extend(joint_reasons)

    # 2. workspace and keep-out boxes
    if any(target):
        target, boundary_reasons = boundary_stage(
            target, np.array(previous_capped, dtype=np.float64), jacobian, position.tolist(),
            limits.workspace, limits.keep_out, inside_margin, ramp_acceleration, limits.max_dt_s,
        )  # fmt: skip
        reasons.extend(boundary_reasons)

    # 3. singularity: below scale_from, or without a target, it cannot act (no probe, no array).
    condition = finite_condition_number(jacobian)
    if not condition <= limits.singularity_scale_from and any(target):
        singular = limit_singularity(
            np.array(target, dtype=np.float64), positions, condition, jacobian_at,
            limits.singularity_scale_from, limits.singularity_halt_at, limits.singularity_leaving_multiplier,
        )  # fmt: skip
        target = singular.joint_velocities_rad_s.tolist()
        reasons.extend(singular.reasons)

    # 4. speed caps
    scale, capped = _cap_scale(target, np.array(target, dtype=np.float64), jacobian, limits)
    if scale < 1.0:
        target = [v * scale for v in target]
        reasons.extend(reason for reason in capped if reason not in reasons)

    # 5. acceleration
    out, rate_limited = rate_stage(target, sent, step_s, ramp_acceleration, braking, brake_deceleration)
    if rate_limited:
        reasons.append(StopProgress.STOP_RAMP if stopping else LimitReason.ACCELERATION_LIMITED)

    # 6. final guard
    command = np.array(out, dtype=np.float64)
    guard, _ = _cap_scale(out, command, jacobian, limits)
    # A command that stage 4 put exactly on a cap may read a rounding error above it: not a rescale.
    if guard < 1.0 - GUARD_SLACK:
        command = command * guard
        out = command.tolist()
        reasons.append(LimitReason.OUTPUT_RESCALED)
    if not all_finite(out):
        return _zero_command(n, (*reasons, LimitReason.OUTPUT_NON_FINITE), condition)
    return LimitedCommand(command, tuple(reasons), non_finite, condition)
