"""Rigid registration of corresponding 3D point sets: the transform between two frames by least squares.

Given the same physical points measured in a child frame (``points_in_child_m``, e.g. a marker's
positions in Motive's frame O, ``points_in_motive_m``) and in a parent frame (``points_in_parent_m``,
e.g. the same positions from the robot's forward kinematics in W, ``points_in_world_m``), find the
rotation R and translation t minimising ``sum_i |R a_i + t - b_i|^2``: the child frame's pose in the
parent frame, ``p_parent = R p_child + t`` (the convention of ``common.rotations``).

The solution is Kabsch's (Umeyama's without scale): centre both sets, ``H = A_c^T B_c``, SVD
``H = U S V^T``, then ``R = V diag(1, 1, d) U^T`` with ``d = sign det(V U^T)``. The ``d`` is the
reflection fix: without it a mirrored or noisy planar set can give det R = -1, a reflection that no
rigid motion produces; with it R is the best *proper* rotation.

A point set is refused (:class:`RegistrationError`, with a :class:`RegistrationProblem` naming why)
when it cannot fix the rotation: fewer than 3 points, or all on one line; and, when the caller says
it matters (``require_non_coplanar``), all in one plane. Spread is measured by the singular values
``s_1 >= s_2 >= s_3`` of the centred set: ``s_k / sqrt(n)`` is the RMS distance of the points from
their centroid along principal axis k [m]. The set is collinear when the second of those spreads is at
most the tolerance, coplanar when the third is, the tolerance being the larger of ``min_spread_m``
(the caller's, in metres: tie it to the measurement noise, since the rotation about a line or plane
is then fixed by the noise, not by the points) and :data:`RELATIVE_SPREAD_TOLERANCE` times the first
spread (below that the set is rank-deficient to rounding). A result whose RMS residual exceeds
``max_rms_m`` is refused too, with the result attached so that the caller can show the residuals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from common.arrays import FloatArray
from common.errors import BodylinkError
from common.rotations import Mat3, Quat, RigidPose, Vec3, matrix_to_quat

RELATIVE_SPREAD_TOLERANCE = 1e-6
"""A principal spread below this fraction of the largest is numerical rank deficiency: float64
rounding of metre-scale coordinates is about 1e-16 m, so such a set decides nothing about the
rotation around its line or plane."""

MIN_POINTS = 3


class RegistrationProblem(StrEnum):
    """Why a point set or a registration was refused."""

    MISMATCHED_SETS = "mismatched_sets"  # not two (n, 3) arrays of the same n
    NON_FINITE = "non_finite"
    TOO_FEW_POINTS = "too_few_points"
    COLLINEAR = "collinear"
    COPLANAR = "coplanar"
    RMS_OVER_THRESHOLD = "rms_over_threshold"


class RegistrationError(BodylinkError):
    """A refused registration: ``problem`` says why; ``result`` is the fit when one was computed
    (an RMS over the threshold), else None."""

    def __init__(
        self, problem: RegistrationProblem, message: str, result: RigidRegistration | None = None
    ) -> None:
        super().__init__(f"{problem}: {message}", problem=problem)
        self.problem = problem
        self.result = result


@dataclass(frozen=True, slots=True)
class RigidRegistration:
    """The least-squares pose of the child frame in the parent frame, and how well it fits.

    Attributes:
        rotation: child-to-parent rotation matrix (det +1).
        position_m: origin of the child frame in the parent frame [m].
        residuals_m: per point, ``|R a_i + t - b_i|`` [m], in the order given.
        rms_m: root mean square of the residuals [m].
        worst_m: the largest residual [m]; ``worst_index`` is its point.
        spreads_m: the centred child set's RMS spread along its three principal axes, largest first [m].
    """

    rotation: Mat3
    position_m: Vec3
    residuals_m: FloatArray
    rms_m: float
    worst_m: float
    worst_index: int
    spreads_m: tuple[float, float, float]

    @property
    def quat_xyzw(self) -> Quat:
        """The rotation as a unit quaternion (x, y, z, w), ``w >= 0``."""
        return matrix_to_quat(self.rotation)

    @property
    def pose(self) -> RigidPose:
        return RigidPose(self.position_m.copy(), self.rotation.copy())

    def transform_points(self, points_in_child_m: FloatArray) -> FloatArray:
        """(n, 3) points given in the child frame, in the parent frame [m]."""
        points = np.asarray(points_in_child_m, dtype=np.float64)
        return np.asarray(points @ self.rotation.T + self.position_m, dtype=np.float64)


def principal_spreads_m(points_m: FloatArray) -> tuple[float, float, float]:
    """RMS distance of (n, 3) points from their centroid along each principal axis, largest first [m]."""
    points = np.asarray(points_m, dtype=np.float64)
    centred = points - points.mean(axis=0)
    values = np.linalg.svd(centred, compute_uv=False) / math.sqrt(len(points))
    padded = np.zeros(3)
    padded[: len(values)] = values  # fewer than 3 points have fewer than 3 singular values
    return float(padded[0]), float(padded[1]), float(padded[2])


def check_point_set(
    points_m: FloatArray, name: str, *, require_non_coplanar: bool = False, min_spread_m: float = 0.0
) -> tuple[float, float, float]:
    """Refuse a set that cannot fix a rotation; return its principal spreads [m].

    Args:
        points_m: (n, 3) points [m].
        name: what the points are (``points_in_motive_m``), for the message.
        require_non_coplanar: refuse points in one plane too.
        min_spread_m: the spread at or below which an axis counts as flat [m] (see the module).

    Raises:
        RegistrationError: ``too_few_points``, ``collinear`` or ``coplanar``.
    """
    count = len(points_m)
    needed = MIN_POINTS + 1 if require_non_coplanar else MIN_POINTS
    if count < needed:
        why = "3 points always lie in one plane; " if require_non_coplanar and count == 3 else ""
        raise RegistrationError(
            RegistrationProblem.TOO_FEW_POINTS,
            f"{name} has {count} points; {why}at least {needed} are needed",
        )
    spreads = principal_spreads_m(points_m)
    tolerance_m = max(min_spread_m, RELATIVE_SPREAD_TOLERANCE * spreads[0])
    described = ", ".join(f"{1000 * spread:.3g}" for spread in spreads)
    if spreads[1] <= tolerance_m:
        raise RegistrationError(
            RegistrationProblem.COLLINEAR,
            f"{name} lie on one line (principal spreads {described} mm; the second must exceed "
            f"{1000 * tolerance_m:.3g} mm): the rotation about that line is undetermined",
        )
    if require_non_coplanar and spreads[2] <= tolerance_m:
        raise RegistrationError(
            RegistrationProblem.COPLANAR,
            f"{name} lie in one plane (principal spreads {described} mm; the third must exceed "
            f"{1000 * tolerance_m:.3g} mm): spread the poses out of that plane",
        )
    return spreads


def register_points(
    points_in_child_m: FloatArray,
    points_in_parent_m: FloatArray,
    *,
    require_non_coplanar: bool = False,
    min_spread_m: float = 0.0,
    max_rms_m: float | None = None,
) -> RigidRegistration:
    """The child frame's pose in the parent frame from corresponding points, by least squares.

    Args:
        points_in_child_m: (n, 3) points in the child frame [m] (e.g. ``points_in_motive_m``).
        points_in_parent_m: the same n points in the parent frame, same order [m]
            (e.g. ``points_in_world_m``).
        require_non_coplanar: refuse sets in one plane (see :func:`check_point_set`).
        min_spread_m: the absolute flatness tolerance [m] (see the module).
        max_rms_m: refuse a fit whose RMS residual exceeds this [m] (None: any).

    Raises:
        RegistrationError: a mismatched, non-finite or degenerate set, or an RMS over ``max_rms_m``.
    """
    child = np.asarray(points_in_child_m, dtype=np.float64)
    parent = np.asarray(points_in_parent_m, dtype=np.float64)
    if child.ndim != 2 or child.shape[1:] != (3,) or child.shape != parent.shape:
        raise RegistrationError(
            RegistrationProblem.MISMATCHED_SETS,
            f"need two (n, 3) arrays of the same n, got {child.shape} and {parent.shape}",
        )
    if not (np.isfinite(child).all() and np.isfinite(parent).all()):
        raise RegistrationError(RegistrationProblem.NON_FINITE, "a point has a NaN or infinite coordinate")
    spreads = check_point_set(
        child, "points_in_child_m", require_non_coplanar=require_non_coplanar, min_spread_m=min_spread_m
    )
    check_point_set(
        parent, "points_in_parent_m", require_non_coplanar=require_non_coplanar, min_spread_m=min_spread_m
    )
    child_centroid = child.mean(axis=0)
    parent_centroid = parent.mean(axis=0)
    covariance = (child - child_centroid).T @ (parent - parent_centroid)
    u, _, vt = np.linalg.svd(covariance)
    # The reflection fix: flip the least significant axis when V U^T would be a reflection.
    d = 1.0 if np.linalg.det(vt.T @ u.T) >= 0.0 else -1.0
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    position = parent_centroid - rotation @ child_centroid
    residuals = np.linalg.norm(child @ rotation.T + position - parent, axis=1)
    worst_index = int(np.argmax(residuals))
    result = RigidRegistration(
        rotation=rotation,
        position_m=position,
        residuals_m=residuals,
        rms_m=float(math.sqrt(np.mean(residuals**2))),
        worst_m=float(residuals[worst_index]),
        worst_index=worst_index,
        spreads_m=spreads,
    )
    if max_rms_m is not None and not result.rms_m <= max_rms_m:
        raise RegistrationError(
            RegistrationProblem.RMS_OVER_THRESHOLD,
            f"RMS residual {1000 * result.rms_m:.3f} mm exceeds the threshold {1000 * max_rms_m:.3f} mm "
            f"(worst {1000 * result.worst_m:.3f} mm at point {worst_index + 1}, counted from 1)",
            result,
        )
    return result
