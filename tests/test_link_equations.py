"""daemon.control.equations: the paper's Eqs. 3-6 one step at a time, as pure functions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose

from common.rotations import axis_angle_to_matrix, rotation_about_z
from daemon.control.equations import body_tip_position, dual_link_step, joystick_step, shape_link

vectors = arrays(np.float64, (3,), elements=st.floats(-2.0, 2.0))
velocities = arrays(np.float64, (3,), elements=st.floats(-0.5, 0.5))
rotations = arrays(np.float64, (3,), elements=st.floats(-3.0, 3.0)).map(axis_angle_to_matrix)
steps_s = st.floats(0.0, 0.1)


def test_body_tip_known_values() -> None:
    """Body turned 90 deg left at (1, 0, 1), link 1 m forward: the tip is 1 m to the world's +y."""
    tip = body_tip_position(rotation_about_z(np.pi / 2), np.array([1.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    assert_allclose(tip, [1.0, 1.0, 1.0], atol=1e-12)


def test_shape_link_known_values() -> None:
    link = shape_link(rotation_about_z(np.pi / 2), np.array([1.0, 0.0, 1.0]), np.array([1.0, 1.0, 1.0]))
    assert_allclose(link, [1.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(rotations, vectors, vectors)
def test_shaped_link_puts_the_tip_on_the_point(
    rotation: np.ndarray, body: np.ndarray, point: np.ndarray
) -> None:
    """Eq. 4 solved for the link at t0, then Eq. 4 again: the tip starts on the effector."""
    link = shape_link(rotation, body, point)
    assert_allclose(body_tip_position(rotation, body, link), point, atol=1e-12)
    # A rotation keeps lengths: the link is as long as the body-to-point distance.
    assert np.isclose(np.linalg.norm(link), np.linalg.norm(point - body))


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(vectors, velocities, steps_s)
def test_joystick_step_is_v_dt(desired: np.ndarray, velocity: np.ndarray, dt_s: float) -> None:
    assert_allclose(joystick_step(desired, velocity, dt_s) - desired, velocity * dt_s, atol=1e-15)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(vectors, rotations, velocities, steps_s)
def test_dual_step_grows_the_link_by_rotated_velocity(
    link: np.ndarray, rotation: np.ndarray, velocity: np.ndarray, dt_s: float
) -> None:
    assert_allclose(
        dual_link_step(link, rotation, velocity, dt_s) - link, rotation.T @ velocity * dt_s, atol=1e-15
    )


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(vectors, rotations, vectors, velocities, steps_s)
def test_dual_step_moves_the_tip_by_v_dt_in_world(
    link: np.ndarray, rotation: np.ndarray, body: np.ndarray, velocity: np.ndarray, dt_s: float
) -> None:
    """The identity behind "dual equals joystick when the body is still": rotating v into E_H and back."""
    before = body_tip_position(rotation, body, link)
    after = body_tip_position(rotation, body, dual_link_step(link, rotation, velocity, dt_s))
    assert_allclose(after - before, velocity * dt_s, atol=1e-12)


def test_inputs_are_not_modified() -> None:
    link, desired, velocity = np.array([1.0, 0.0, 0.0]), np.array([0.5, 0.5, 0.5]), np.array([0.1, 0.2, 0.3])
    dual_link_step(link, np.eye(3), velocity, 0.01)
    joystick_step(desired, velocity, 0.01)
    assert_allclose(link, [1.0, 0.0, 0.0])
    assert_allclose(desired, [0.5, 0.5, 0.5])
