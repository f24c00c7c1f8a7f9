"""The joint-space stages of the output limiter (see :mod:`daemon.limit.output_limiter`), as pure
functions: sanitising the raw command, the joint-limit margins, and the rate limit.

Units: joint speeds [rad/s], accelerations [rad/s^2], times [s].

Each stage is written once, on plain lists of floats (the limiter's tick works on 6 or 7 joints,
where a numpy call costs more than the arithmetic); the public functions wrap it for arrays. The
list code reproduces numpy's results bit for bit: the operations are the same IEEE ones, in the
same order, and the reductions below keep numpy's rules (a NaN wins a max; ``np.maximum`` returns
its second argument on a tie, which matters for signed zeros).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.arrays import FloatArray
from common.reasons import LimitReason, joint_limit

BoolArray = NDArray[np.bool_]


def max_abs(values: Sequence[float]) -> float:
    """``np.abs(values).max()`` of a non-empty list: NaN if any value is NaN, as numpy gives."""
    magnitudes = [abs(value) for value in values]
    largest = max(magnitudes)
    total = sum(magnitudes)  # NaN exactly when a magnitude is NaN (they are all >= 0)
    return largest if total == total else math.nan


def all_finite(values: Sequence[float]) -> bool:
    return all(map(math.isfinite, values))


def clip_symmetric(value: float, bound: float) -> float:
    """``np.clip(values, -bound, bound)`` with a scalar bound >= 0, signed zeros as numpy gives them."""
    if value < -bound:
        return -bound
    return bound if value > bound else value


class SanitizedTarget(NamedTuple):
    target_rad_s: FloatArray
    reasons: tuple[str, ...]
    non_finite: bool


def sanitize_target(raw_rad_s: FloatArray, stopping: bool, joint_speed_rad_s: FloatArray) -> SanitizedTarget:
    """Stage 0: zero for a non-finite raw command or a stop; a finite one scaled into the joint caps.

    The early uniform scaling changes nothing the later caps would not (they scale uniformly too), but keeps
    a 1e300 from overflowing the Jacobian products of the next stages.
    """
    raw = np.asarray(raw_rad_s, dtype=np.float64).tolist()
    target, reasons, non_finite = sanitized(raw, stopping, np.asarray(joint_speed_rad_s).tolist())
    return SanitizedTarget(np.array(target, dtype=np.float64), reasons, non_finite)


def sanitized(
    raw_rad_s: list[float], stopping: bool, joint_speed_rad_s: Sequence[float]
) -> tuple[list[float], tuple[str, ...], bool]:
    """:func:`sanitize_target` on lists: the target, the reasons, whether the raw command was non-finite."""
    if not all_finite(raw_rad_s):
        return [0.0] * len(joint_speed_rad_s), (LimitReason.COMMAND_NON_FINITE,), True
    if stopping:
        return [0.0] * len(joint_speed_rad_s), (), False
    largest = max(map(abs, raw_rad_s))
    if largest == 0.0:
        return [0.0] * len(joint_speed_rad_s), (), False
    # Divide by the largest value first: |raw| / cap itself overflows for raw near 1.8e308.
    unit = [value / largest for value in raw_rad_s]
    worst_per_unit = max([abs(u) / cap for u, cap in zip(unit, joint_speed_rad_s, strict=True)])
    if largest * worst_per_unit > 1.0:
        return [u / worst_per_unit for u in unit], (LimitReason.JOINT_SPEED_CAPPED,), False
    return list(raw_rad_s), (), False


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
    margins = joint_margins_rad(
        np.asarray(previous_rad_s, dtype=np.float64).tolist(),
        base_margin_rad, stop_deceleration_rad_s2, largest_acceleration_rad_s2, tick_s,
    )  # fmt: skip
    return np.array(margins, dtype=np.float64)


def joint_margins_rad(
    previous_rad_s: list[float],
    base_margin_rad: float,
    stop_deceleration_rad_s2: float,
    largest_acceleration_rad_s2: float,
    tick_s: float,
) -> list[float]:
    """:func:`joint_limit_margins_rad` on lists."""
    growth = largest_acceleration_rad_s2 * tick_s
    twice_deceleration = 2.0 * stop_deceleration_rad_s2
    margins = []
    for speed in previous_rad_s:
        reachable = abs(speed) + growth
        braking = reachable * reachable / twice_deceleration + reachable * tick_s
        margins.append(base_margin_rad if base_margin_rad > braking else braking)  # np.maximum
    return margins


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
    arrays = (target_rad_s, previous_rad_s, joint_positions_rad, lower_limits_rad, upper_limits_rad)
    target, inside, braking, reasons = joint_margin_stage(
        *(np.asarray(values, dtype=np.float64).tolist() for values in (*arrays, margins_rad))
    )
    inside_margin, braking_joints = np.array(inside, dtype=bool), np.array(braking, dtype=bool)
    return JointLimitResult(np.array(target, dtype=np.float64), inside_margin, braking_joints, reasons)


def joint_margin_stage(
    target_rad_s: list[float],
    previous_rad_s: list[float],
    joint_positions_rad: list[float],
    lower_limits_rad: Sequence[float],
    upper_limits_rad: Sequence[float],
    margins_rad: list[float],
) -> tuple[list[float], list[bool], list[bool], tuple[str, ...]]:
    """:func:`limit_joint_margins` on lists: target, inside_margin, braking, reasons."""
    target = list(target_rad_s)
    inside = [False] * len(target)
    braking = [False] * len(target)
    reasons = []
    for i, (position, lower, upper, margin) in enumerate(
        zip(joint_positions_rad, lower_limits_rad, upper_limits_rad, margins_rad, strict=True)
    ):
        near_lower = position <= lower + margin
        near_upper = position >= upper - margin
        if not (near_lower or near_upper):
            continue
        inside[i] = True
        speed, previous = target[i], previous_rad_s[i]
        blocked = (near_lower and speed < 0.0) or (near_upper and speed > 0.0)
        braking[i] = (near_lower and previous < 0.0) or (near_upper and previous > 0.0)
        if blocked:
            target[i] = 0.0
        if blocked or braking[i]:
            reasons.append(joint_limit(i + 1))
    return target, inside, braking, tuple(reasons)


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
    out, limited = rate_stage(
        np.asarray(target_rad_s, dtype=np.float64).tolist(),
        np.asarray(previous_rad_s, dtype=np.float64).tolist(),
        step_s, acceleration_rad_s2, np.asarray(braking, dtype=bool).tolist(), brake_deceleration_rad_s2,
    )  # fmt: skip
    return np.array(out, dtype=np.float64), limited


def rate_stage(
    target_rad_s: list[float],
    previous_rad_s: list[float],
    step_s: float,
    acceleration_rad_s2: float,
    braking: list[bool],
    brake_deceleration_rad_s2: float,
) -> tuple[list[float], bool]:
    """:func:`limit_rate` on lists."""
    delta = [target - previous for target, previous in zip(target_rad_s, previous_rad_s, strict=True)]
    any_braking = any(braking)
    free_delta = delta
    if any_braking:
        free_delta = [0.0 if locked else d for d, locked in zip(delta, braking, strict=True)]
    largest = max_abs(free_delta)
    reach = acceleration_rad_s2 * step_s
    limited = largest > reach
    if limited:
        fraction = reach / largest
        out = [previous + fraction * d for previous, d in zip(previous_rad_s, free_delta, strict=True)]
    elif any_braking:
        # Reached: exactly the target (previous + (target - previous) may differ from it by an ulp).
        out = [p if locked else t for t, p, locked in zip(target_rad_s, previous_rad_s, braking, strict=True)]
    else:
        out = list(target_rad_s)
    if any_braking:
        brake_reach = brake_deceleration_rad_s2 * step_s
        for i, locked in enumerate(braking):
            if not locked:
                continue
            d = delta[i]
            if abs(d) > brake_reach:
                limited = True
                out[i] = previous_rad_s[i] + clip_symmetric(d, brake_reach)
            else:
                out[i] = target_rad_s[i]
    return out, limited
