"""The joint-space stages of the output limiter (see :mod:`daemon.limit.output_limiter`), as pure
functions: sanitising the raw command, the joint-limit margins, and the rate limit.

Units: joint speeds [rad/s], accelerations [rad/s^2], times [s].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.arrays import FloatArray

BoolArray = NDArray[np.bool_]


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


def clamped_dt_s(dt_s: float, max_dt_s: float) -> float:
    """``dt`` clamped to [0, max_dt]; NaN gives 0 (no step), +inf gives max_dt [s]."""
    if not dt_s > 0.0:  # also NaN
        return 0.0
    return min(dt_s, max_dt_s)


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
