"""Axis conventions of the headset: Unity's left-handed frame to the right-handed robot convention.

Unity is left-handed with X right, Y up, Z forward. The robot convention is right-handed with
x forward, y left, z up. A point's coordinates map with the signed permutation

    M = [[0, 0, 1],      p_rh = M @ p_unity = (z, -x, y)
         [-1, 0, 0],
         [0, 1, 0]]

and ``det(M) = -1``: the change of handedness is a reflection, not a rotation. A rotation matrix
written in Unity coordinates (Unity's quaternion-to-matrix formula is numerically the standard
one; only the sense of a positive angle differs) maps by conjugation, ``R_rh = M R_unity M^T``,
which is again a proper rotation. Its axis transforms as a pseudovector, ``axis_rh =
det(M) M axis_unity``, while the angle is unchanged, so the quaternion maps as

    (qx, qy, qz, qw) -> -(M @ (qx, qy, qz)), qw = (-qz, qx, -qy, qw).

Reordering the components without the signs (``(qz, -qx, qy, qw)``) would turn every rotation
the wrong way. Conjugating the head's own axes with the same M also makes the head frame H
right-handed: x where the user looks, y to their left, z up through the top of the head.
"""

from __future__ import annotations

import numpy as np

from common.rotations import Mat3, Quat, RigidPose, Vec3, as_vec3, quat_normalized
from protocol.headset import HeadsetFrame

UNITY_TO_RIGHT_HANDED: Mat3 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""M: Unity coordinates (X right, Y up, Z forward) to right-handed (x forward, y left, z up)."""


def position_unity_to_right_handed(position_unity: object) -> Vec3:
    """Right-handed coordinates (x forward, y left, z up) of a point given in Unity's axes [m]."""
    x, y, z = as_vec3(position_unity)
    return np.array([z, -x, y])


def quat_unity_to_right_handed(quat_unity_xyzw: object) -> Quat:
    """Right-handed quaternion (x, y, z, w) of a rotation given as a Unity quaternion.

    The result is normalised; it is the quaternion of ``M R_unity M^T`` (see the module docstring).
    """
    qx, qy, qz, qw = quat_normalized(quat_unity_xyzw)
    return np.array([-qz, qx, -qy, qw])


def position_right_handed_to_unity(position_right_handed: object) -> Vec3:
    """Unity coordinates of a point given in the right-handed axes [m] (inverse of the map above)."""
    x, y, z = as_vec3(position_right_handed)
    return np.array([-y, z, x])


def quat_right_handed_to_unity(quat_right_handed_xyzw: object) -> Quat:
    """Unity quaternion of a right-handed rotation (inverse of :func:`quat_unity_to_right_handed`)."""
    qx, qy, qz, qw = quat_normalized(quat_right_handed_xyzw)
    return np.array([qy, -qz, -qx, qw])


def rotation_unity_to_right_handed(rotation_unity: Mat3) -> Mat3:
    """The reference map of a rotation matrix: ``M R_unity M^T`` (tests check the quaternion map on it)."""
    rotation = np.asarray(rotation_unity, dtype=np.float64)
    return np.asarray(UNITY_TO_RIGHT_HANDED @ rotation @ UNITY_TO_RIGHT_HANDED.T, dtype=np.float64)


def head_in_headset_world(position: object, quat_xyzw: object, frame: HeadsetFrame) -> RigidPose:
    """The right-handed head frame H in the right-handed headset world W_AR.

    Args:
        position: head origin in W_AR, in the axes named by ``frame`` [m].
        quat_xyzw: head orientation in W_AR, in the axes named by ``frame``; normalised here.
        frame: ``unity_left_handed`` (converted) or ``right_handed_z_up`` (taken as is).

    Returns:
        The pose of H in W_AR, both right-handed, z up.
    """
    if frame == "unity_left_handed":
        return RigidPose.from_position_quat(
            position_unity_to_right_handed(position), quat_unity_to_right_handed(quat_xyzw)
        )
    if frame == "right_handed_z_up":
        return RigidPose.from_position_quat(position, quat_xyzw)
    raise ValueError(f"unknown headset frame {frame!r}")


def tracked_frame_in_world(
    head_in_headset_world_pose: RigidPose,
    headset_world_in_world: RigidPose,
    tracked_frame_in_head: RigidPose | None = None,
) -> RigidPose:
    """The tracked frame E_H in the common world W: ``T_W->W_AR * T_W_AR->H * T_H->E_H``.

    Args:
        head_in_headset_world_pose: head frame H in W_AR, right-handed (from :func:`head_in_headset_world`).
        headset_world_in_world: the registration, W_AR in W.
        tracked_frame_in_head: fixed offset of E_H in H; None means E_H is H.

    Returns:
        The pose of E_H in W.
    """
    head_in_world = headset_world_in_world.compose(head_in_headset_world_pose)
    if tracked_frame_in_head is None:
        return head_in_world
    return head_in_world.compose(tracked_frame_in_head)
