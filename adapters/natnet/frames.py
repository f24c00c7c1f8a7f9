"""Coordinate frames of the NatNet adapter: Motive's Y-up axes to Z-up, then the registration.

Motive streams in a right-handed frame with Y up (metres). bodylink's world W is Z up. The two are
related by C, the +90 deg rotation about X, which takes Motive's Y (up) to Z:

    p_zup = C p_yup = (x, -z, y),    R_zup = C R_yup C^T.

For the quaternion, conjugating by C rotates its vector part by C and keeps w, so the conversion
is the exact component map (qx, qy, qz, qw) -> (qx, -qz, qy, qw): no rounding, and the handedness
is kept (C is a proper rotation, unlike a left-handed Unity map). Then the registration
``motive_in_world`` (the pose of that Z-up Motive frame in W) gives the pose in W.

Prefer Motive's default Y-up streaming: its "Z up" option has been inconsistent across versions.
"""

from __future__ import annotations

import numpy as np

from common.rotations import (
    QUAT_NORM_LIMIT,
    Mat3,
    Quat,
    Vec3,
    quat_multiply,
    quat_norm_error,
    quat_normalized,
    quat_to_matrix,
)

#: C: Motive's Y-up axes expressed in the Z-up frame (columns: Motive's x, y, z in Z-up axes).
ROTATION_YUP_TO_ZUP: Mat3 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: A pose stream's quaternion may be off unit length by f32 rounding; further off is corrupt.
UNIT_QUAT_TOLERANCE = QUAT_NORM_LIMIT  # the one rule for live poses (common.rotations)


def position_yup_to_zup(position_yup_m: object) -> Vec3:
    """``(x, y, z)`` in Motive's Y-up frame -> ``(x, -z, y)`` in the Z-up frame [m]."""
    x, y, z = np.asarray(position_yup_m, dtype=np.float64).reshape(3)
    return np.array([x, -z, y])


def quat_yup_to_zup(quat_yup_xyzw: object) -> Quat:
    """Orientation (x, y, z, w) in Motive's Y-up frame -> the same orientation in the Z-up frame.

    Equals ``matrix_to_quat(C @ quat_to_matrix(q) @ C.T)`` up to sign, but exactly.
    """
    qx, qy, qz, qw = np.asarray(quat_yup_xyzw, dtype=np.float64).reshape(4)
    return np.array([qx, -qz, qy, qw])


class Registration:
    """The pose of the (Z-up) Motive frame in W, applied to every tracked pose.

    Args:
        position_m: origin of the Motive frame in W [m].
        quat_xyzw: orientation of the Motive frame in W (normalised here).
    """

    def __init__(
        self, position_m: object = (0.0, 0.0, 0.0), quat_xyzw: object = (0.0, 0.0, 0.0, 1.0)
    ) -> None:
        self.position_m: Vec3 = np.asarray(position_m, dtype=np.float64).reshape(3)
        self.quat_xyzw: Quat = quat_normalized(quat_xyzw)
        self.rotation: Mat3 = quat_to_matrix(self.quat_xyzw)

    def pose_in_world(self, position_zup_m: Vec3, quat_zup_xyzw: Quat) -> tuple[Vec3, Quat]:
        """Position [m] and orientation (x, y, z, w) in W of a pose given in the Z-up Motive frame.

        The identity registration returns its inputs bit for bit.
        """
        position = np.asarray(self.rotation @ position_zup_m + self.position_m, dtype=np.float64)
        return position, quat_multiply(self.quat_xyzw, quat_zup_xyzw)


def motive_pose_in_world(
    position_yup_m: object, quat_yup_xyzw: object, registration: Registration
) -> tuple[Vec3, Quat]:
    """A pose as Motive streams it (Y up) -> position [m] and quaternion (x, y, z, w) in W.

    Raises:
        ValueError: a non-finite value, or a quaternion off unit length by more than
            :data:`UNIT_QUAT_TOLERANCE` (not a rotation: refused rather than silently normalised).
    """
    position = position_yup_to_zup(position_yup_m)
    quat = quat_yup_to_zup(quat_yup_xyzw)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quat))):
        raise ValueError("non-finite pose")
    if quat_norm_error(quat) > UNIT_QUAT_TOLERANCE:
        raise ValueError(f"quaternion {quat.tolist()} is not unit length")
    return registration.pose_in_world(position, quat)
