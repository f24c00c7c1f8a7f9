"""common.rotations: quaternion (x, y, z, w) and matrix conventions, axis-angle, rigid poses.

Known rotations pin the conventions down (R maps child coordinates to parent, Hamilton product);
property tests cover round trips over random rotations, including the near-180 degree ones that
take the other branches of Shepperd's method.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose

from common.rotations import (
    RigidPose,
    as_vec3,
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_quat,
    norm,
    quat_multiply,
    quat_normalized,
    quat_to_matrix,
    rotation_about_z,
)

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
quats = (
    arrays(np.float64, (4,), elements=finite)
    .filter(lambda q: np.linalg.norm(q) > 0.1)
    .map(lambda q: q / np.linalg.norm(q))
)
# Rotation vectors with angle below pi (where the axis-angle of a rotation is unique).
rotation_vectors = arrays(np.float64, (3,), elements=st.floats(-1.8, 1.8)).filter(
    lambda v: np.linalg.norm(v) < np.pi - 1e-3
)
positions = arrays(np.float64, (3,), elements=st.floats(-2.0, 2.0))
poses = st.builds(RigidPose.from_position_quat, positions, quats)

EX, EY, EZ = np.eye(3)


def _same_rotation_quat(a: np.ndarray, b: np.ndarray) -> bool:
    """q and -q are the same rotation."""
    return bool(np.allclose(a, b, atol=1e-9) or np.allclose(a, -b, atol=1e-9))


# Known rotations ---------------------------------------------------------------------------------
def test_quarter_turn_about_z_maps_x_to_y() -> None:
    half = np.sqrt(0.5)
    rotation = quat_to_matrix([0.0, 0.0, half, half])
    assert_allclose(rotation @ EX, EY, atol=1e-12)
    assert_allclose(rotation @ EY, -EX, atol=1e-12)
    assert_allclose(rotation, rotation_about_z(np.pi / 2), atol=1e-12)
    assert_allclose(rotation, axis_angle_to_matrix([0.0, 0.0, np.pi / 2]), atol=1e-12)


@pytest.mark.parametrize(
    ("quat_xyzw", "axis", "image"),
    [
        ((np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)), EY, EZ),  # +90 deg about x: y -> z
        ((0.0, np.sqrt(0.5), 0.0, np.sqrt(0.5)), EZ, EX),  # +90 deg about y: z -> x
        ((1.0, 0.0, 0.0, 0.0), EY, -EY),  # 180 deg about x
        ((0.0, 0.0, 0.0, 1.0), EX, EX),  # identity
    ],
)
def test_known_rotations(quat_xyzw: tuple[float, ...], axis: np.ndarray, image: np.ndarray) -> None:
    assert_allclose(quat_to_matrix(quat_xyzw) @ axis, image, atol=1e-12)


def test_identity_quaternion_and_matrix() -> None:
    assert_allclose(quat_to_matrix([0, 0, 0, 1]), np.eye(3))
    assert_allclose(matrix_to_quat(np.eye(3)), [0, 0, 0, 1])
    assert_allclose(matrix_to_axis_angle(np.eye(3)), np.zeros(3))
    assert_allclose(axis_angle_to_matrix(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize(
    "axis", [EX, EY, EZ, np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0), np.array([1.0, -2.0, 3.0]) / np.sqrt(14.0)]
)
def test_half_turns_round_trip(axis: np.ndarray) -> None:
    """180 degrees: trace -1, every non-trace branch of Shepperd's method."""
    rotation = axis_angle_to_matrix(np.pi * axis)
    quat = matrix_to_quat(rotation)
    assert _same_rotation_quat(quat, np.append(axis, 0.0))
    assert_allclose(quat_to_matrix(quat), rotation, atol=1e-12)
    rotation_vector = matrix_to_axis_angle(rotation)
    assert np.linalg.norm(rotation_vector) == pytest.approx(np.pi)
    assert_allclose(axis_angle_to_matrix(rotation_vector), rotation, atol=1e-12)


def test_rotation_about_z_composes_by_adding_angles() -> None:
    assert_allclose(rotation_about_z(0.3) @ rotation_about_z(0.4), rotation_about_z(0.7), atol=1e-12)


# Round trips -------------------------------------------------------------------------------------
@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(quats)
def test_quat_to_matrix_is_a_rotation(quat: np.ndarray) -> None:
    rotation = quat_to_matrix(quat)
    assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(quats)
def test_quat_matrix_quat_round_trip(quat: np.ndarray) -> None:
    back = matrix_to_quat(quat_to_matrix(quat))
    assert back[3] >= 0.0
    assert np.linalg.norm(back) == pytest.approx(1.0)
    assert _same_rotation_quat(back, quat)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(quats)
def test_matrix_quat_matrix_round_trip(quat: np.ndarray) -> None:
    rotation = quat_to_matrix(quat)
    assert_allclose(quat_to_matrix(matrix_to_quat(rotation)), rotation, atol=1e-12)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(quats, st.floats(0.1, 10.0))
def test_quaternion_scale_does_not_matter(quat: np.ndarray, scale: float) -> None:
    assert_allclose(quat_to_matrix(scale * quat), quat_to_matrix(quat), atol=1e-12)
    assert_allclose(quat_to_matrix(-quat), quat_to_matrix(quat), atol=1e-12)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(quats, quats)
def test_hamilton_product_matches_matrix_product(a: np.ndarray, b: np.ndarray) -> None:
    """``a * b`` applies b first, then a: R(a b) = R(a) R(b)."""
    assert_allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(rotation_vectors)
def test_axis_angle_round_trip(rotation_vector: np.ndarray) -> None:
    assert_allclose(matrix_to_axis_angle(axis_angle_to_matrix(rotation_vector)), rotation_vector, atol=1e-9)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(rotation_vectors)
def test_axis_angle_matches_the_quaternion_of_half_the_angle(rotation_vector: np.ndarray) -> None:
    angle = float(np.linalg.norm(rotation_vector))
    axis = rotation_vector / angle if angle > 1e-12 else EX
    quat = np.append(np.sin(angle / 2.0) * axis, np.cos(angle / 2.0))
    rotation = axis_angle_to_matrix(rotation_vector)
    assert_allclose(rotation, quat_to_matrix(quat), atol=1e-12)
    assert_allclose(rotation @ axis, axis, atol=1e-12)  # the axis is fixed


@settings(max_examples=100, deadline=None)
@given(quats)
def test_axis_angle_of_any_rotation_is_geodesic(quat: np.ndarray) -> None:
    rotation = quat_to_matrix(quat)
    rotation_vector = matrix_to_axis_angle(rotation)
    assert 0.0 <= np.linalg.norm(rotation_vector) <= np.pi + 1e-12
    assert_allclose(axis_angle_to_matrix(rotation_vector), rotation, atol=1e-9)


def test_tiny_rotation_vector_survives() -> None:
    tiny = np.array([1e-9, -2e-9, 3e-9])
    assert_allclose(matrix_to_axis_angle(axis_angle_to_matrix(tiny)), tiny, atol=1e-15)


# Input checking ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "bad", [[0.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [np.inf, 0, 0, 1]]
)
def test_quat_normalized_rejects_quaternions_without_direction(bad: list[float]) -> None:
    with pytest.raises(ValueError):
        quat_normalized(bad)


def test_as_vec3_checks_shape() -> None:
    assert_allclose(as_vec3([[1], [2], [3]]), [1.0, 2.0, 3.0])
    assert as_vec3((1, 2, 3)).dtype == np.float64
    with pytest.raises(ValueError):
        as_vec3([1.0, 2.0])


# Rigid poses -------------------------------------------------------------------------------------
def test_pose_transform_point_known() -> None:
    pose = RigidPose(np.array([1.0, 2.0, 3.0]), rotation_about_z(np.pi / 2))
    assert_allclose(pose.transform_point(EX), [1.0, 3.0, 3.0], atol=1e-12)
    assert_allclose(RigidPose.identity().transform_point(EX), EX)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(poses, poses, positions)
def test_compose_applies_child_first(parent: RigidPose, child: RigidPose, point: np.ndarray) -> None:
    composed = parent.compose(child)
    assert_allclose(
        composed.transform_point(point), parent.transform_point(child.transform_point(point)), atol=1e-12
    )


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(poses, poses, poses)
def test_compose_is_associative(a: RigidPose, b: RigidPose, c: RigidPose) -> None:
    left, right = a.compose(b).compose(c), a.compose(b.compose(c))
    assert_allclose(left.position, right.position, atol=1e-12)
    assert_allclose(left.rotation, right.rotation, atol=1e-12)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(poses, positions)
def test_inverse_undoes_the_pose(pose: RigidPose, point: np.ndarray) -> None:
    for identity in (pose.compose(pose.inverse()), pose.inverse().compose(pose)):
        assert_allclose(identity.position, np.zeros(3), atol=1e-12)
        assert_allclose(identity.rotation, np.eye(3), atol=1e-12)
    assert_allclose(pose.inverse().transform_point(pose.transform_point(point)), point, atol=1e-12)
    twice = pose.inverse().inverse()
    assert_allclose(twice.position, pose.position, atol=1e-12)
    assert_allclose(twice.rotation, pose.rotation, atol=1e-12)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(positions, quats)
def test_pose_from_position_quat_round_trip(position: np.ndarray, quat: np.ndarray) -> None:
    pose = RigidPose.from_position_quat(position, quat)
    assert_allclose(pose.position, position)
    assert _same_rotation_quat(pose.quat_xyzw, quat)


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=8))
def test_norm_is_numpys_own_to_the_bit(values: list[float]) -> None:
    """``norm`` stands in for ``np.linalg.norm`` in the tick: it must give the same bits."""
    vector = np.array(values)
    assert norm(vector) == float(np.linalg.norm(vector))
