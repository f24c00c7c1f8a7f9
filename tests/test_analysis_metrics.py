"""apps.analysis.metrics: each metric of the paper against answers computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from apps.analysis.metrics import (
    angle_axis,
    completion_time_s,
    control_distribution,
    kept_axes,
    mixed_control_distribution,
    normalised_time,
    rotation_matrices,
    total_body_displacement,
)

IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


def _quat(axis: tuple[float, float, float], angle_rad: float) -> np.ndarray:
    unit = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return np.concatenate([unit * math.sin(angle_rad / 2), [math.cos(angle_rad / 2)]])


def test_a_quarter_turn_about_z_is_the_matrix_written_by_hand() -> None:
    assert_allclose(
        rotation_matrices(_quat((0, 0, 1), math.pi / 2)), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15
    )


@pytest.mark.parametrize(
    ("matrix", "expected"),
    [
        ([[0, -1, 0], [1, 0, 0], [0, 0, 1]], (0.0, 0.0, math.pi / 2)),  # 90 deg about z
        ([[1, 0, 0], [0, -1, 0], [0, 0, -1]], (math.pi, 0.0, 0.0)),  # half a turn about x
        ([[-1, 0, 0], [0, 1, 0], [0, 0, -1]], (0.0, math.pi, 0.0)),  # half a turn about y
        # x -> y -> z -> x: 120 deg about (1, 1, 1) / sqrt(3)
        ([[0, 0, 1], [1, 0, 0], [0, 1, 0]], (2 * math.pi / 3 / math.sqrt(3),) * 3),
        (np.eye(3), (0.0, 0.0, 0.0)),
    ],
)
def test_a_known_rotation_gives_its_known_angle_axis(
    matrix: list[list[float]], expected: tuple[float, ...]
) -> None:
    assert_allclose(angle_axis(np.array(matrix, dtype=np.float64)), expected, atol=1e-12)


def test_half_a_turn_has_the_angle_pi_whichever_sign_the_axis_takes() -> None:
    vector = angle_axis(rotation_matrices(_quat((0, 1, 1), math.pi)))
    assert_allclose(np.linalg.norm(vector), math.pi, atol=1e-12)
    assert_allclose(np.abs(vector), [0, math.pi / math.sqrt(2), math.pi / math.sqrt(2)], atol=1e-9)


def test_tbd_is_in_the_body_frame_at_t0() -> None:
    # At t0 the trunk is turned 30 deg to the left of W's x: forward (cos 30, sin 30, 0), left
    # (-sin 30, cos 30, 0). It moves 10 cm forward, 3 cm to its right and 1 cm down, and turns
    # 20 deg more to the left: X 0.10, Y 0.03, Z 0.01 m; gamma 20 deg.
    yaw = math.radians(30)
    forward, left = np.array([math.cos(yaw), math.sin(yaw), 0]), np.array([-math.sin(yaw), math.cos(yaw), 0])
    p0 = np.array([1.0, 2.0, 1.5])
    pf = p0 + 0.10 * forward - 0.03 * left + np.array([0, 0, -0.01])
    tbd = total_body_displacement(p0, _quat((0, 0, 1), yaw), pf, _quat((0, 0, 1), yaw + math.radians(20)))
    assert_allclose(tbd, [0.10, 0.03, 0.01, 0.0, 0.0, math.radians(20)], atol=1e-12)


def test_a_lean_forward_is_a_rotation_about_the_body_y_axis() -> None:
    q0 = _quat((0, 0, 1), -math.pi / 2)  # facing W's -y
    # A lean of 0.2 rad about the trunk's own left axis, composed on the right (body axes); about
    # W's axes it would be a turn about W's x, alpha.
    r = rotation_matrices(q0) @ rotation_matrices(_quat((0, 1, 0), 0.2))
    tbd = total_body_displacement(np.zeros(3), q0, np.zeros(3), _matrix_quat(r))
    assert_allclose(tbd, [0, 0, 0, 0, 0.2, 0], atol=1e-12)


def _matrix_quat(r: np.ndarray) -> np.ndarray:
    vector = angle_axis(r)
    angle = float(np.linalg.norm(vector))
    return _quat(tuple(vector / angle), angle)  # type: ignore[arg-type]


def test_a_target_validated_at_once_has_zero_time_and_zero_tbd() -> None:
    position, q = np.array([0.9, 0.2, 1.3]), _quat((0.3, -0.2, 1.0), 0.7)
    assert completion_time_s(12.5, 12.5) == 0.0
    assert_allclose(total_body_displacement(position, q, position, q), np.zeros(6), atol=1e-15)
    assert_allclose(normalised_time(np.array([12.5]), 12.5, 12.5), [0.0])


def test_a_missing_body_pose_gives_no_tbd() -> None:
    nan_q = np.full(4, np.nan)
    assert np.all(np.isnan(total_body_displacement(np.zeros(3), nan_q, np.zeros(3), IDENTITY_Q)))


def test_a_known_split_of_body_and_joystick_gives_known_b_and_j() -> None:
    # Body frame at t0 = W (identity). The desired point moves (10, 4, 1) cm; the joystick
    # lengthened the link by (2, 4, 0) cm: delta_J = (2, 4, 0), delta_B = (8, 0, 1) cm.
    link = np.array([[0.5, 0.0, 0.1], [0.51, 0.02, 0.1], [0.52, 0.04, 0.1]])
    desired = np.array([[1.0, 1.0, 1.0], [1.05, 1.02, 1.005], [1.10, 1.04, 1.01]])
    b, j, total = control_distribution(IDENTITY_Q, link, desired)
    assert_allclose(total, [0.10, 0.04, 0.01], atol=1e-15)
    assert_allclose(b[-1, :2], [0.8, 0.0], atol=1e-12)
    assert_allclose(j[-1, :2], [0.2, 1.0], atol=1e-12)
    assert_allclose(b[1, :2], [0.4, 0.0], atol=1e-12)  # half way: half of each
    assert_allclose(j[1, :2], [0.1, 0.5], atol=1e-12)
    assert np.all(np.isnan(b[:, 2])) and np.all(np.isnan(j[:, 2]))  # Z moved 1 cm: left out
    assert_allclose(b[-1, :2] + j[-1, :2], [1.0, 1.0], atol=1e-12)


def test_the_split_is_taken_in_the_body_frame_at_t0() -> None:
    # Facing W's +y: the desired point's 12 cm along W's +y is 12 cm along the body's X.
    q0 = _quat((0, 0, 1), math.pi / 2)
    link = np.array([[0.8, 0.0, 0.0], [0.83, 0.0, 0.0]])  # the joystick gave 3 cm of depth
    desired = np.array([[0.0, 0.0, 1.0], [0.0, 0.12, 1.0]])
    b, j, total = control_distribution(q0, link, desired)
    assert_allclose(total, [0.12, 0.0, 0.0], atol=1e-12)
    assert_allclose([b[-1, 0], j[-1, 0]], [0.75, 0.25], atol=1e-12)


def test_in_mixed_mode_the_joystick_share_is_its_travel_in_the_body_frame_at_t0() -> None:
    # Facing W's +y (body X = W +y, body Y = W -x): the point moved 12 cm along W +y (depth) and 5 cm
    # along W -x (the body's left); the joystick's travel was the 12 cm of depth, the body the rest.
    q0 = _quat((0, 0, 1), math.pi / 2)
    travel = np.array([[0.0, 0.0, 0.0], [0.0, 0.06, 0.0], [0.0, 0.12, 0.0]])
    desired = np.array([[0.0, 0.0, 1.0], [-0.02, 0.06, 1.0], [-0.05, 0.12, 1.0]])
    b, j, total = mixed_control_distribution(q0, travel, desired)
    assert_allclose(total, [0.12, 0.05, 0.0], atol=1e-12)
    assert_allclose(j[-1, :2], [1.0, 0.0], atol=1e-12)
    assert_allclose(b[-1, :2], [0.0, 1.0], atol=1e-12)
    assert_allclose([b[1, 1], j[1, 0]], [0.4, 0.5], atol=1e-12)
    assert np.all(np.isnan(b[:, 2]))  # Z did not move: left out


def test_the_2_cm_rule_leaves_out_exactly_the_axes_under_2_cm() -> None:
    assert kept_axes(np.array([0.0199999, -0.02, 0.5])).tolist() == [False, True, True]
    assert kept_axes(np.array([-0.03, 0.0, 0.019])).tolist() == [True, False, False]
    link = np.zeros((2, 3))
    desired = np.array([[0.0, 0.0, 0.0], [0.0199999, -0.02, 0.5]])
    b, j, _ = control_distribution(IDENTITY_Q, link, desired)
    assert np.isnan(b[-1, 0]) and np.isnan(j[-1, 0])
    assert_allclose(b[-1, 1:], [1.0, 1.0])  # all body: the link did not change
    assert_allclose(j[-1, 1:], [0.0, 0.0])
