"""Rotations and rigid poses, the one place where frame conventions are written down.

Conventions used throughout bodylink:

- Quaternions are ``quat_xyzw`` = (x, y, z, w), Hamilton product, as NatNet, Pinocchio's
  coefficients and the Zenoh messages use them. They are unit-norm; ``w >= 0`` is *not* enforced
  (q and -q are the same rotation).
- ``R_a_to_b`` / ``rotation_body_in_world`` maps coordinates expressed in the child frame into the
  parent frame: ``p_world = R_body_in_world @ p_body + position_body_in_world``. This is the paper's
  ``R_{W -> E_H}``.
- Every length is in metres, every angle in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.arrays import FloatArray

Vec3 = NDArray[np.float64]
Quat = NDArray[np.float64]
Mat3 = NDArray[np.float64]


def as_vec3(values: object) -> Vec3:
    """Return ``values`` as a float64 array of shape (3,), or raise ``ValueError``."""
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.shape != (3,):
        raise ValueError(f"expected 3 values, got shape {array.shape}")
    return array


QUAT_NORM_LIMIT = 0.1
"""The furthest a live pose's quaternion norm may be from 1 and still be a rotation read with noise.

One rule for every pose source: beyond this limit a decoded message or a device pose is not a
rotation at all and is dropped where it is decoded (``not_unit``); within it, the quaternion travels
on with its norm, and the body guard judges it by ``safety.quat_norm_tolerance`` (at most this
limit), then normalises it. Configured transforms have their own, tighter rule (a typo):
``common.config_base.CONFIG_QUAT_NORM_TOLERANCE``."""


def quat_norm_error(quat_xyzw: object) -> float:
    """``| |q| - 1 |`` of a quaternion (NaN for a non-finite one)."""
    q = np.asarray(quat_xyzw, dtype=np.float64).reshape(-1)
    return abs(math.sqrt(q.dot(q)) - 1.0)


def quat_normalized(quat_xyzw: object) -> Quat:
    """Return the unit quaternion along ``quat_xyzw``; raise ``ValueError`` on a zero or non-finite one."""
    q = np.asarray(quat_xyzw, dtype=np.float64).reshape(-1)
    if q.shape != (4,):
        raise ValueError(f"expected 4 quaternion coefficients, got shape {q.shape}")
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"quaternion {q.tolist()} has no direction")
    return q / norm


def quat_to_matrix(quat_xyzw: object) -> Mat3:
    """Rotation matrix of a quaternion (x, y, z, w); the quaternion is normalised first."""
    x, y, z, w = quat_normalized(quat_xyzw).tolist()  # floats: the same IEEE products, cheaper
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rotation: Mat3) -> Quat:
    """Quaternion (x, y, z, w) of a rotation matrix, with ``w >= 0`` (Shepperd's method)."""
    # The nine entries as floats: the same IEEE operations as on numpy scalars, without their cost.
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(rotation, dtype=np.float64).tolist()
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = np.array([(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s])
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = np.array([0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s])
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = np.array([(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = np.array([(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s])
    q = q / norm(q)
    return q if q[3] >= 0.0 else -q


def norm(vector: FloatArray) -> float:
    """Euclidean norm of a 1-D vector: ``np.linalg.norm``'s own arithmetic (``sqrt(v . v)``), the same
    bits, without its argument handling (it runs several times a tick)."""
    return math.sqrt(vector.dot(vector))


def quat_multiply(a_xyzw: Quat, b_xyzw: Quat) -> Quat:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    ax, ay, az, aw = a_xyzw
    bx, by, bz, bw = b_xyzw
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def axis_angle_to_matrix(rotation_vector: object) -> Mat3:
    """Rotation matrix of a rotation vector (axis times angle [rad]), Rodrigues' formula."""
    v = as_vec3(rotation_vector)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.asarray(np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx), dtype=np.float64)


def matrix_to_axis_angle(rotation: Mat3) -> Vec3:
    """Rotation vector (axis times geodesic angle in [0, pi] [rad]) of a rotation matrix."""
    q = matrix_to_quat(rotation)  # w >= 0, so the angle is in [0, pi]
    sin_half = norm(q[:3])
    if sin_half < 1e-12:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(sin_half, q[3])
    return np.asarray(q[:3] / sin_half * angle, dtype=np.float64)


def rotation_about_z(angle_rad: float) -> Mat3:
    """Rotation by ``angle_rad`` about the z axis."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True)
class RigidPose:
    """A frame's pose in a parent frame: ``p_parent = rotation @ p_child + position``.

    Attributes:
        position: origin of the child frame in the parent frame [m], shape (3,).
        rotation: child-to-parent rotation matrix, shape (3, 3).
    """

    position: Vec3
    rotation: Mat3

    @staticmethod
    def from_position_quat(position: object, quat_xyzw: object) -> RigidPose:
        return RigidPose(as_vec3(position), quat_to_matrix(quat_xyzw))

    @staticmethod
    def identity() -> RigidPose:
        return RigidPose(np.zeros(3), np.eye(3))

    @property
    def quat_xyzw(self) -> Quat:
        return matrix_to_quat(self.rotation)

    def transform_point(self, point_in_child: Vec3) -> Vec3:
        """Coordinates in the parent frame of a point given in the child frame [m]."""
        return np.asarray(self.rotation @ point_in_child + self.position, dtype=np.float64)

    def compose(self, child: RigidPose) -> RigidPose:
        """``self * child``: the pose of ``child``'s frame in ``self``'s parent frame."""
        return RigidPose(self.transform_point(child.position), self.rotation @ child.rotation)

    def inverse(self) -> RigidPose:
        rotation_t = self.rotation.T
        return RigidPose(-rotation_t @ self.position, rotation_t)
