"""Speed scaling near a singularity, by MoveIt Servo's rule.

The condition number of the full 6 x n Jacobian (largest over smallest singular value) grows without bound
at a singularity. Speed is scaled down linearly as it rises from ``scale_from`` and halted at ``halt_at``;
when the command carries the arm away from the singularity (the condition number a short step ahead is
lower) both thresholds are ``leaving_multiplier`` times wider, so the operator can always back out.

Pure functions; the Jacobian at the probed joints comes from a callable (the robot model).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from common.arrays import FloatArray
from common.linalg import singular_values
from common.reasons import LimitReason

# How far ahead the probe looks, as a time step along the target [s]: short enough to be local.
PROBE_S = 0.01


def condition_number(jacobian: FloatArray) -> float:
    """``sigma_max / sigma_min`` of ``jacobian``; ``inf`` when it is singular or not finite."""
    if not np.isfinite(jacobian).all():
        return math.inf
    return finite_condition_number(np.asarray(jacobian, dtype=np.float64))


def finite_condition_number(jacobian: FloatArray) -> float:
    """:func:`condition_number` of a finite float64 2-D ``jacobian`` (the caller checked it)."""
    values = singular_values(jacobian)
    smallest = values[-1]
    if smallest <= 0.0:
        return math.inf
    return values[0] / smallest


def singularity_scale(condition: float, scale_from: float, halt_at: float) -> float:
    """1 below ``scale_from``, linear down to 0 at ``halt_at``, 0 above (and for a NaN condition)."""
    if condition <= scale_from:
        return 1.0
    if condition < halt_at:
        return (halt_at - condition) / (halt_at - scale_from)
    return 0.0


class SingularityResult(NamedTuple):
    """Attributes:
    joint_velocities_rad_s: the scaled target [rad/s].
    scale: the factor applied, in [0, 1].
    leaving: True when the probe found the condition number falling.
    reasons: ``singularity_scaled`` or ``singularity_halt`` when the scale is below 1.
    """

    joint_velocities_rad_s: FloatArray
    scale: float
    leaving: bool
    reasons: tuple[str, ...]


def limit_singularity(
    target_rad_s: FloatArray,
    joint_positions_rad: FloatArray,
    condition: float,
    jacobian_at: Callable[[FloatArray], FloatArray],
    scale_from: float,
    halt_at: float,
    leaving_multiplier: float,
    probe_s: float = PROBE_S,
) -> SingularityResult:
    """Scale ``target`` by the singularity rule.

    Args:
        target_rad_s: the command so far [rad/s], shape (n,).
        joint_positions_rad: the current joints [rad].
        condition: condition number of the current Jacobian.
        jacobian_at: the 6 x n Jacobian at other joint positions.
        scale_from / halt_at: the thresholds toward the singularity.
        leaving_multiplier: both thresholds are multiplied by this (>= 1) when leaving it.
        probe_s: the probe looks at ``q + target * probe_s`` [s].
    """
    # Below scale_from the scale is 1 whichever way the arm moves (the multiplier only widens the
    # thresholds), and a zero target goes nowhere: no probe, which saves a Jacobian and an SVD.
    if condition <= scale_from or not target_rad_s.any():
        return SingularityResult(target_rad_s, 1.0, False, ())
    ahead = condition_number(jacobian_at(joint_positions_rad + target_rad_s * probe_s))
    leaving = ahead < condition  # a non-finite probe counts as approaching
    widen = leaving_multiplier if leaving else 1.0
    scale = singularity_scale(condition, scale_from * widen, halt_at * widen)
    if scale >= 1.0:
        return SingularityResult(target_rad_s, 1.0, leaving, ())
    reason = LimitReason.SINGULARITY_HALT if scale <= 0.0 else LimitReason.SINGULARITY_SCALED
    return SingularityResult(target_rad_s * scale, scale, leaving, (reason,))
