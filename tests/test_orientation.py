"""Orientation control (6 DOF), the pure functions (``daemon.control.orientation``) and their
identities: a zero angular velocity, a still body and a zero gain are the held orientation (the
paper's); steps about one axis compose; with gain 1 the effector turns exactly as the body does."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from common.rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotation_about_z
from daemon.control.orientation import angle_between, body_orientation, joystick_orientation_step, limit_lead

vectors = st.tuples(*[st.floats(-2.0, 2.0, allow_nan=False)] * 3).map(np.array)
unit_vectors = vectors.filter(lambda v: np.linalg.norm(v) > 1e-3).map(lambda v: v / np.linalg.norm(v))
rotations = vectors.map(axis_angle_to_matrix)


def orthonormal_error(rotation: np.ndarray) -> float:
    return float(np.abs(rotation.T @ rotation - np.eye(3)).max())


# -------------------------------------------------------------------------- the identities


@settings(max_examples=50, deadline=None)
@given(rotations, st.floats(0.0, 0.1))
def test_a_zero_rotation_velocity_is_the_held_orientation(desired: np.ndarray, dt_s: float) -> None:
    assert_array_equal(joystick_orientation_step(desired, np.zeros(3), dt_s), desired)


@settings(max_examples=50, deadline=None)
@given(rotations, rotations)
def test_a_still_body_is_the_held_orientation(effector_t0: np.ndarray, body: np.ndarray) -> None:
    for gain in (0.5, 1.0, 2.0):
        assert_allclose(body_orientation(effector_t0, body, body, gain), effector_t0, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(rotations, rotations, rotations)
def test_a_zero_gain_is_the_held_orientation(
    effector_t0: np.ndarray, body_t0: np.ndarray, body: np.ndarray
) -> None:
    assert_array_equal(body_orientation(effector_t0, body_t0, body, 0.0), effector_t0)


@settings(max_examples=50, deadline=None)
@given(rotations, unit_vectors, st.floats(-0.8, 0.8), st.floats(-0.8, 0.8))
def test_two_steps_about_one_axis_are_one_step_of_the_sum(
    desired: np.ndarray, axis: np.ndarray, speed_a: float, speed_b: float
) -> None:
    dt_s = 0.5
    twice = joystick_orientation_step(
        joystick_orientation_step(desired, speed_a * axis, dt_s), speed_b * axis, dt_s
    )
    once = joystick_orientation_step(desired, (speed_a + speed_b) * axis, dt_s)
    assert_allclose(twice, once, atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(rotations, rotations, st.floats(-math.pi + 1e-3, math.pi - 1e-3))
def test_with_gain_one_a_yaw_of_the_body_yaws_the_effector_by_as_much(
    effector_t0: np.ndarray, body_t0: np.ndarray, theta: float
) -> None:
    yaw = rotation_about_z(theta)
    desired = body_orientation(effector_t0, body_t0, yaw @ body_t0, 1.0)
    assert_allclose(desired, yaw @ effector_t0, atol=1e-12)
    assert_allclose(matrix_to_axis_angle(desired @ effector_t0.T), [0.0, 0.0, theta], atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(rotations, rotations, unit_vectors, st.floats(0.0, 1.0), st.floats(0.0, 2.0))
def test_the_gain_is_a_fraction_of_the_body_s_rotation_vector(
    effector_t0: np.ndarray, body_t0: np.ndarray, axis: np.ndarray, angle: float, gain: float
) -> None:
    body = axis_angle_to_matrix(axis * angle) @ body_t0
    desired = body_orientation(effector_t0, body_t0, body, gain)
    assert_allclose(desired, axis_angle_to_matrix(gain * angle * axis) @ effector_t0, atol=1e-9)


def test_the_integrated_orientation_stays_orthonormal() -> None:
    random = np.random.default_rng(14)
    desired = np.eye(3)
    for _ in range(5_000):  # 25 s of armed ticks at 200 Hz
        desired = joystick_orientation_step(desired, random.normal(0.0, 0.6, 3), 0.005)
    assert orthonormal_error(desired) < 1e-14 and np.linalg.det(desired) == pytest.approx(1.0, abs=1e-14)


def test_the_lead_is_capped_along_the_same_axis_and_not_below_it() -> None:
    effector = rotation_about_z(0.3)
    desired = axis_angle_to_matrix([0.0, 1.2, 0.0]) @ effector
    capped, limited = limit_lead(desired, effector, math.radians(30.0))
    assert limited and angle_between(capped, effector) == pytest.approx(math.radians(30.0))
    assert_allclose(matrix_to_axis_angle(capped @ effector.T), [0.0, math.radians(30.0), 0.0], atol=1e-12)
    inside = axis_angle_to_matrix([0.1, 0.0, 0.0]) @ effector
    assert limit_lead(inside, effector, math.radians(30.0)) == (inside, False)
