"""Unity left-handed to right-handed conversion, and registration of the head pose into W."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from adapters.hololens.frames import (
    UNITY_TO_RIGHT_HANDED,
    head_in_headset_world,
    position_right_handed_to_unity,
    position_unity_to_right_handed,
    quat_right_handed_to_unity,
    quat_unity_to_right_handed,
    rotation_unity_to_right_handed,
    tracked_frame_in_world,
)
from common.rotations import RigidPose, quat_to_matrix

finite = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False, allow_infinity=False)
vectors = st.tuples(finite, finite, finite).map(np.array)
quaternions = (
    st.tuples(finite, finite, finite, finite)
    .filter(lambda q: math.sqrt(sum(v * v for v in q)) > 1e-3)
    .map(lambda q: np.array(q) / np.linalg.norm(q))
)


def quat_about(axis: tuple[float, float, float], angle_deg: float) -> np.ndarray:
    """Quaternion (x, y, z, w) of a rotation by ``angle_deg`` about a unit ``axis``, numerically."""
    half = math.radians(angle_deg) / 2.0
    return np.array([*(math.sin(half) * np.array(axis)), math.cos(half)])


def unity_rotation(quat_unity: np.ndarray) -> np.ndarray:
    # Unity's quaternion-to-matrix formula is numerically the standard one.
    return quat_to_matrix(quat_unity)


def test_position_map_is_a_reflection() -> None:
    assert_allclose(np.linalg.det(UNITY_TO_RIGHT_HANDED), -1.0)
    # 1 m right, 2 m up, 3 m forward in Unity is 3 m forward, 1 m right (y = -1), 2 m up.
    assert_allclose(position_unity_to_right_handed([1.0, 2.0, 3.0]), [3.0, -1.0, 2.0])


@pytest.mark.slow
@given(quaternions)
def test_quaternion_map_equals_matrix_conjugation(quat_unity: np.ndarray) -> None:
    expected = rotation_unity_to_right_handed(unity_rotation(quat_unity))
    assert_allclose(quat_to_matrix(quat_unity_to_right_handed(quat_unity)), expected, atol=1e-12)
    assert_allclose(np.linalg.det(expected), 1.0, atol=1e-12)


@pytest.mark.slow
@given(quaternions, vectors)
def test_rotating_then_converting_equals_converting_then_rotating(
    quat_unity: np.ndarray, point: np.ndarray
) -> None:
    rotated_in_unity = unity_rotation(quat_unity) @ point
    rotated_in_rh = quat_to_matrix(quat_unity_to_right_handed(quat_unity)) @ position_unity_to_right_handed(
        point
    )
    assert_allclose(position_unity_to_right_handed(rotated_in_unity), rotated_in_rh, atol=1e-9)


@pytest.mark.slow
@given(quaternions, vectors)
def test_inverse_maps_round_trip(quat: np.ndarray, point: np.ndarray) -> None:
    assert_allclose(position_unity_to_right_handed(position_right_handed_to_unity(point)), point)
    assert_allclose(quat_unity_to_right_handed(quat_right_handed_to_unity(quat)), quat, atol=1e-12)


def test_plain_reordering_would_turn_the_wrong_way() -> None:
    quat_unity = quat_about((0.0, 1.0, 0.0), -90.0)
    reordered = np.array([quat_unity[2], -quat_unity[0], quat_unity[1], quat_unity[3]])  # M q, no det
    correct = quat_to_matrix(quat_unity_to_right_handed(quat_unity))
    assert not np.allclose(quat_to_matrix(reordered), correct)
    assert_allclose(quat_to_matrix(reordered), correct.T, atol=1e-12)  # the inverse rotation


# Known head motions. In left-handed Unity a positive angle is clockwise seen from the axis tip:
# turning the head left is -90 deg about Y (up), looking up -90 deg about X (right), tilting the
# right ear down -90 deg about Z (forward).
@pytest.mark.parametrize(
    ("unity_axis", "unity_angle_deg", "rh_axis", "rh_angle_deg", "forward_after", "up_after"),
    [
        ((0.0, 1.0, 0.0), -90.0, (0.0, 0.0, 1.0), 90.0, (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),  # turn left
        ((0.0, 1.0, 0.0), 90.0, (0.0, 0.0, 1.0), -90.0, (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),  # turn right
        ((1.0, 0.0, 0.0), -90.0, (0.0, 1.0, 0.0), -90.0, (0.0, 0.0, 1.0), (-1.0, 0.0, 0.0)),  # look up
        ((0.0, 0.0, 1.0), -90.0, (1.0, 0.0, 0.0), 90.0, (1.0, 0.0, 0.0), (0.0, -1.0, 0.0)),  # right ear down
    ],
)
def test_known_head_rotations(
    unity_axis: tuple[float, float, float],
    unity_angle_deg: float,
    rh_axis: tuple[float, float, float],
    rh_angle_deg: float,
    forward_after: tuple[float, float, float],
    up_after: tuple[float, float, float],
) -> None:
    quat_unity = quat_about(unity_axis, unity_angle_deg)
    # The Unity head's forward (Z) and up (Y) after the motion, read in right-handed axes.
    forward_unity = unity_rotation(quat_unity) @ np.array([0.0, 0.0, 1.0])
    up_unity = unity_rotation(quat_unity) @ np.array([0.0, 1.0, 0.0])
    assert_allclose(position_unity_to_right_handed(forward_unity), forward_after, atol=1e-12)
    assert_allclose(position_unity_to_right_handed(up_unity), up_after, atol=1e-12)
    # The converted quaternion is the expected right-handed rotation, and it moves H's own axes
    # (x forward, z up) the same way.
    rotation_rh = quat_to_matrix(quat_unity_to_right_handed(quat_unity))
    assert_allclose(rotation_rh, quat_to_matrix(quat_about(rh_axis, rh_angle_deg)), atol=1e-12)
    assert_allclose(rotation_rh[:, 0], forward_after, atol=1e-12)
    assert_allclose(rotation_rh[:, 2], up_after, atol=1e-12)


def test_head_in_headset_world_reads_the_named_convention() -> None:
    position_rh = np.array([0.5, -0.2, 1.6])
    quat_rh = quat_about((0.0, 0.0, 1.0), 30.0)
    from_unity = head_in_headset_world(
        position_right_handed_to_unity(position_rh), quat_right_handed_to_unity(quat_rh), "unity_left_handed"
    )
    from_rh = head_in_headset_world(position_rh, quat_rh, "right_handed_z_up")
    for pose in (from_unity, from_rh):
        assert_allclose(pose.position, position_rh, atol=1e-12)
        assert_allclose(pose.rotation, quat_to_matrix(quat_rh), atol=1e-12)


def test_registration_and_tracked_frame_offset() -> None:
    # W_AR is yawed 90 deg left in W and offset by (1, 2, 0); E_H sits 0.2 m below the head.
    headset_world_in_world = RigidPose.from_position_quat([1.0, 2.0, 0.0], quat_about((0.0, 0.0, 1.0), 90.0))
    tracked_in_head = RigidPose.from_position_quat([0.0, 0.0, -0.2], [0.0, 0.0, 0.0, 1.0])
    # The head stands 1 m forward of W_AR's origin, 1.6 m up, looking along W_AR's y (left).
    head = RigidPose.from_position_quat([1.0, 0.0, 1.6], quat_about((0.0, 0.0, 1.0), 90.0))
    pose = tracked_frame_in_world(head, headset_world_in_world, tracked_in_head)
    # W_AR's x is W's y: the head is at (1, 3, 1.6) in W, E_H 0.2 m lower; it looks along W's -x.
    assert_allclose(pose.position, [1.0, 3.0, 1.4], atol=1e-12)
    assert_allclose(pose.rotation @ [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], atol=1e-12)
    assert_allclose(tracked_frame_in_world(head, RigidPose.identity()).position, head.position)
