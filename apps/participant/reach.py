"""Where a simulated participant's body can put the link's tip, in body mode: the why behind a target
it cannot reach.

In body mode the tip is ``R_a(q) l0 + p_a(q)``: the link ``l0`` shaped at the neutral posture (t0),
carried by the marker's pose at posture ``q`` (yaw, pitch, roll, step; :mod:`apps.participant.thorax`)
with the motion since t0 amplified (``control.amplification``;
:func:`daemon.control.equations.amplified_body_pose`). :func:`closest_reach` finds the posture
within the participant's mobility profile that brings the tip nearest a target (bounded least
squares from a few starts, sway left out): a target whose gap exceeds the task's tolerance is out
of reach for that body, whatever its strategy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from adapters.loopback.config import SimulatedOperatorConfig
from apps.participant.thorax import Stance, ThoraxKinematics
from common.rotations import Vec3, quat_to_matrix
from daemon.control.equations import amplified_body_pose, body_tip_position, shape_link

STARTS = ((0.0, 0.0, 0.0, 0.0), (0.5, 0.5, 0.0, 0.5), (-0.5, -0.5, 0.0, -0.5), (0.5, -0.5, 0.5, -0.5))
"""The starting postures, as shares of each limit (a gap is a minimum over all of them)."""


@dataclass(frozen=True, slots=True)
class Reach:
    """The nearest the tip gets to a target.

    Attributes:
        gap_m: the distance left [m].
        posture: the posture that gets there (yaw, pitch, roll [rad], step [m]).
        pinned: per degree of freedom, True where that posture is at the edge of the range.
    """

    gap_m: float
    posture: tuple[float, float, float, float]
    pinned: tuple[bool, bool, bool, bool]


def closest_reach(
    config: SimulatedOperatorConfig,
    stance: Stance,
    start_point_in_world: Vec3,
    target_in_world: Vec3,
    rotation_gain: float = 1.0,
    translation_gain: float = 1.0,
    pivot_in_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Reach:
    """The posture within ``config``'s mobility profile that brings the body-mode tip nearest
    ``target_in_world`` [m], the link shaped at neutral to ``start_point_in_world`` [m]."""
    thorax = ThoraxKinematics(stance)
    position0, quat0 = thorax.marker(0.0, 0.0, 0.0, 0.0)
    rotation0, p0 = quat_to_matrix(quat0), np.array(position0)
    link = shape_link(rotation0, p0, np.asarray(start_point_in_world, dtype=np.float64))
    target = np.asarray(target_in_world, dtype=np.float64)
    limits = np.array([*config.posture_limits_rad, config.body_step_range_m])
    pivot = np.array(pivot_in_body_m, dtype=np.float64)

    def gap_squared(posture: np.ndarray) -> float:
        position, quat = thorax.marker(*(float(value) for value in posture))
        rotation, moved = amplified_body_pose(
            rotation0, p0, quat_to_matrix(quat), np.array(position), rotation_gain, translation_gain, pivot
        )
        offset = body_tip_position(rotation, moved, link) - target
        return float(offset @ offset)

    bounds = [(-limit, limit) for limit in limits]
    best = min(
        (
            minimize(gap_squared, np.array(start) * limits, method="L-BFGS-B", bounds=bounds)
            for start in STARTS
        ),
        key=lambda result: float(result.fun),
    )
    posture = tuple(float(value) for value in best.x)
    pinned = tuple(
        bool(abs(value) >= limit * (1.0 - 1e-6)) for value, limit in zip(posture, limits, strict=True)
    )
    return Reach(float(np.sqrt(best.fun)), posture, pinned)  # type: ignore[arg-type]
