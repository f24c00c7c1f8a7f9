"""common.registration: rigid point-set registration (Kabsch without scale) and its refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from common.registration import (
    RegistrationError,
    RegistrationProblem,
    check_point_set,
    principal_spreads_m,
    register_points,
)
from common.rotations import axis_angle_to_matrix, quat_to_matrix

# A tetrahedron of points in the child frame [m].
TETRAHEDRON_IN_CHILD_M = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def test_a_quarter_turn_and_a_shift_are_recovered_exactly() -> None:
    # R = +90 deg about z: x -> y, y -> -x; t = (1, 2, 3). Worked by hand:
    points_in_world_m = np.array([[1.0, 2.0, 3.0], [1.0, 3.0, 3.0], [0.0, 2.0, 3.0], [1.0, 2.0, 4.0]])
    result = register_points(TETRAHEDRON_IN_CHILD_M, points_in_world_m, require_non_coplanar=True)
    np.testing.assert_allclose(
        result.rotation, [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], atol=1e-12
    )
    np.testing.assert_allclose(result.position_m, [1.0, 2.0, 3.0], atol=1e-12)
    half = math.sqrt(0.5)
    np.testing.assert_allclose(result.quat_xyzw, [0.0, 0.0, half, half], atol=1e-12)
    assert result.rms_m < 1e-12 and result.worst_m < 1e-12
    np.testing.assert_allclose(result.transform_points(TETRAHEDRON_IN_CHILD_M), points_in_world_m, atol=1e-12)


def test_a_mirrored_set_gets_the_best_proper_rotation_not_the_reflection() -> None:
    # The parent set is the child set mirrored in x (x -> -x): a reflection fits it exactly, but no
    # rigid motion is a reflection. H = A^T B = diag(-2, 4.5, 8); over proper rotations trace(R H)
    # is largest for R = I (10.5), so the answer is the identity with the two x points 2 m off.
    child_m = np.array([[1, 0, 0], [-1, 0, 0], [0, 1.5, 0], [0, -1.5, 0], [0, 0, 2], [0, 0, -2]], dtype=float)
    parent_m = child_m * np.array([-1.0, 1.0, 1.0])
    result = register_points(child_m, parent_m, require_non_coplanar=True)
    assert np.linalg.det(result.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(result.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(result.position_m, np.zeros(3), atol=1e-12)
    np.testing.assert_allclose(result.residuals_m, [2.0, 2.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert result.rms_m == pytest.approx(math.sqrt(8.0 / 6.0))
    assert result.worst_m == pytest.approx(2.0) and result.worst_index in (0, 1)


def test_a_planar_set_is_recovered_with_a_proper_rotation_unless_planes_are_refused() -> None:
    child_m = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.2, 0.0], [0.3, 0.2, 0.0], [0.1, 0.4, 0.0]])
    rotation = axis_angle_to_matrix([0.4, -1.1, 2.0])
    parent_m = child_m @ rotation.T + np.array([0.5, -0.2, 1.0])
    result = register_points(child_m, parent_m)
    np.testing.assert_allclose(result.rotation, rotation, atol=1e-12)
    assert result.rms_m < 1e-12
    with pytest.raises(RegistrationError) as refused:
        register_points(child_m, parent_m, require_non_coplanar=True)
    assert refused.value.problem is RegistrationProblem.COPLANAR
    assert "one plane" in str(refused.value)


def test_a_planar_set_mirrored_in_its_plane_is_a_half_turn_not_a_reflection() -> None:
    # Points in z = 0 mirrored in x: both diag(-1, 1, 1) (a reflection) and the half turn about y,
    # diag(-1, 1, -1), map them exactly; H = diag(-a, b, 0) leaves the third axis's sign to the SVD,
    # and only the reflection fix makes the answer the rotation.
    child_m = np.array([[0.4, 0.0, 0.0], [-0.1, 0.3, 0.0], [0.2, -0.5, 0.0], [-0.3, -0.1, 0.0]])
    parent_m = child_m * np.array([-1.0, 1.0, 1.0])
    result = register_points(child_m, parent_m)
    np.testing.assert_allclose(result.rotation, np.diag([-1.0, 1.0, -1.0]), atol=1e-12)
    assert result.rms_m < 1e-12


def test_fewer_than_three_points_are_refused_naming_the_count() -> None:
    with pytest.raises(RegistrationError) as refused:
        register_points(TETRAHEDRON_IN_CHILD_M[:2], TETRAHEDRON_IN_CHILD_M[:2])
    assert refused.value.problem is RegistrationProblem.TOO_FEW_POINTS
    assert "has 2 points" in str(refused.value) and "at least 3" in str(refused.value)
    with pytest.raises(RegistrationError) as planar:
        register_points(TETRAHEDRON_IN_CHILD_M[:3], TETRAHEDRON_IN_CHILD_M[:3], require_non_coplanar=True)
    assert planar.value.problem is RegistrationProblem.TOO_FEW_POINTS
    assert "at least 4" in str(planar.value)


def test_collinear_points_are_refused_with_the_reason() -> None:
    line_m = np.outer(np.linspace(0.0, 1.0, 6), [1.0, 2.0, -0.5]) + np.array([0.1, 0.2, 0.3])
    with pytest.raises(RegistrationError) as refused:
        register_points(line_m, line_m + 1.0)
    assert refused.value.problem is RegistrationProblem.COLLINEAR
    assert "points_in_child_m lie on one line" in str(refused.value)
    assert refused.value.evidence["problem"] == "collinear"


def test_points_barely_off_a_line_are_collinear_under_an_absolute_tolerance() -> None:
    # 1 mm off a 1 m line: enough for the numbers, not for a caller whose noise is 2 mm.
    points_m = np.array([[0.0, 0.0, 0.0], [0.5, 0.001, 0.0], [1.0, 0.0, 0.0], [0.25, 0.0, 0.001]])
    assert check_point_set(points_m, "points_m")[1] > 0.0
    with pytest.raises(RegistrationError) as refused:
        check_point_set(points_m, "points_in_motive_m", min_spread_m=0.002)
    assert refused.value.problem is RegistrationProblem.COLLINEAR
    assert "points_in_motive_m" in str(refused.value)


def test_mismatched_and_non_finite_sets_are_refused() -> None:
    with pytest.raises(RegistrationError) as mismatched:
        register_points(TETRAHEDRON_IN_CHILD_M, TETRAHEDRON_IN_CHILD_M[:3])
    assert mismatched.value.problem is RegistrationProblem.MISMATCHED_SETS
    broken = TETRAHEDRON_IN_CHILD_M.copy()
    broken[2, 1] = math.nan
    with pytest.raises(RegistrationError) as non_finite:
        register_points(TETRAHEDRON_IN_CHILD_M, broken)
    assert non_finite.value.problem is RegistrationProblem.NON_FINITE


def _noisy_pair(sigma_m: float, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    child_m = rng.uniform(-0.5, 0.5, size=(count, 3))
    rotation = axis_angle_to_matrix([0.3, 0.2, -1.4])
    parent_m = child_m @ rotation.T + np.array([1.0, -2.0, 0.5]) + rng.normal(0.0, sigma_m, (count, 3))
    return child_m, parent_m


def test_noise_of_sigma_gives_the_rms_least_squares_predicts() -> None:
    # sigma per axis on n points, 6 parameters fitted: E[rms^2] = 3 sigma^2 (n - 2) / n.
    sigma_m, count = 0.001, 400
    result = register_points(*_noisy_pair(sigma_m, count, seed=3))
    expected_m = sigma_m * math.sqrt(3.0 * (count - 2) / count)
    assert result.rms_m == pytest.approx(expected_m, rel=0.1)
    assert result.worst_m > result.rms_m


def test_an_rms_over_the_threshold_is_refused_with_the_fit_attached() -> None:
    child_m, parent_m = _noisy_pair(0.001, 50, seed=4)
    with pytest.raises(RegistrationError) as refused:
        register_points(child_m, parent_m, max_rms_m=0.0005)
    assert refused.value.problem is RegistrationProblem.RMS_OVER_THRESHOLD
    assert refused.value.result is not None and refused.value.result.rms_m > 0.0005
    assert "exceeds the threshold 0.500 mm" in str(refused.value)
    assert register_points(child_m, parent_m, max_rms_m=0.005).rms_m < 0.005


def test_principal_spreads_of_a_box_are_its_half_extents() -> None:
    # The 8 corners of a 2 x 4 x 6 box: the RMS distance along each axis is the half extent.
    corners_m = np.array([[x, y, z] for x in (-1, 1) for y in (-2, 2) for z in (-3, 3)], dtype=float)
    np.testing.assert_allclose(principal_spreads_m(corners_m), [3.0, 2.0, 1.0], atol=1e-12)


_coordinate = st.floats(-1.0, 1.0, allow_nan=False)
_points = st.lists(st.tuples(_coordinate, _coordinate, _coordinate), min_size=4, max_size=16)
_quaternion = st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 4)
_translation = st.tuples(*[st.floats(-10.0, 10.0, allow_nan=False)] * 3)


@settings(max_examples=100, deadline=None)
@given(points=_points, quat=_quaternion, translation=_translation)
def test_random_rigid_transforms_are_recovered_to_1e_9(
    points: list[tuple[float, float, float]],
    quat: tuple[float, float, float, float],
    translation: tuple[float, float, float],
) -> None:
    assume(math.sqrt(sum(q * q for q in quat)) > 0.1)
    child_m = np.array(points)
    spreads = principal_spreads_m(child_m)
    assume(spreads[2] > 0.05 * spreads[0] and spreads[0] > 0.05)  # well spread, not coplanar
    rotation = quat_to_matrix(quat)
    parent_m = child_m @ rotation.T + np.array(translation)
    result = register_points(child_m, parent_m, require_non_coplanar=True)
    np.testing.assert_allclose(result.rotation, rotation, atol=1e-9)
    np.testing.assert_allclose(result.position_m, translation, atol=1e-9)
    assert result.rms_m < 1e-9


@settings(max_examples=100, deadline=None)
@given(order=st.permutations(range(12)), seed=st.integers(0, 2**16))
def test_the_fit_does_not_depend_on_the_order_of_the_points(order: list[int], seed: int) -> None:
    child_m, parent_m = _noisy_pair(0.002, 12, seed)
    forward = register_points(child_m, parent_m)
    shuffled = register_points(child_m[order], parent_m[order])
    np.testing.assert_allclose(shuffled.rotation, forward.rotation, atol=1e-12)
    np.testing.assert_allclose(shuffled.position_m, forward.position_m, atol=1e-12)
    np.testing.assert_allclose(shuffled.residuals_m, forward.residuals_m[order], atol=1e-12)
    assert shuffled.rms_m == pytest.approx(forward.rms_m, rel=1e-12)
