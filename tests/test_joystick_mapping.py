"""adapters.joystick_mapping: deadband, gain, and the device-to-world signed permutation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose
from pydantic import ValidationError

from adapters.joystick_mapping import (
    JoystickMappingConfig,
    apply_deadband,
    axes_matrix,
    joystick_velocity_in_world,
)

deadbands = st.floats(0.0, 0.49)
deflections = arrays(np.float64, (3,), elements=st.floats(-1.5, 1.5))


@settings(max_examples=100, deadline=None)
@given(deadbands, st.data())
def test_zero_inside_the_deadband(deadband: float, data: st.DataObject) -> None:
    inside = data.draw(arrays(np.float64, (3,), elements=st.floats(-deadband, deadband)))
    assert_allclose(apply_deadband(inside, deadband), np.zeros(3), atol=0.0)


@settings(max_examples=100, deadline=None)
@given(deadbands, st.floats(1e-9, 1e-3), st.sampled_from([-1.0, 1.0]))
def test_continuous_at_the_deadband_edge(deadband: float, epsilon: float, sign: float) -> None:
    """Just past the edge the output is tiny (no step), and grows with slope 1 / (1 - deadband)."""
    value = apply_deadband(np.full(3, sign * (deadband + epsilon)), deadband)
    assert_allclose(value, sign * epsilon / (1.0 - deadband), rtol=1e-6, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(deadbands)
def test_full_deflection_gives_full_scale(deadband: float) -> None:
    assert_allclose(apply_deadband(np.array([1.0, -1.0, 1.0]), deadband), [1.0, -1.0, 1.0])
    # Beyond full scale is clipped, not amplified.
    assert_allclose(apply_deadband(np.array([3.0, -2.0, 1.2]), deadband), [1.0, -1.0, 1.0])


@settings(max_examples=100, deadline=None)
@given(deadbands, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_deadband_is_odd_and_monotone(deadband: float, a: float, b: float) -> None:
    low, high = sorted((a, b))
    out_low, out_high = (
        apply_deadband(np.array([low, -low, 0.0]), deadband),
        apply_deadband(np.array([high, -high, 0.0]), deadband),
    )
    assert out_low[0] <= out_high[0]
    assert out_low[1] == pytest.approx(-out_low[0])
    assert out_high[1] == pytest.approx(-out_high[0])


@settings(max_examples=100, deadline=None)
@given(st.floats(0.01, 0.5), deadbands)
def test_full_deflection_gives_the_gain(gain_m_s: float, deadband: float) -> None:
    mapping = JoystickMappingConfig(gain_m_s=gain_m_s, deadband=deadband)
    for axis in range(3):
        deflection = np.zeros(3)
        deflection[axis] = 1.0
        expected = np.zeros(3)
        expected[axis] = gain_m_s
        assert_allclose(joystick_velocity_in_world(deflection, mapping), expected)
    diagonal = joystick_velocity_in_world(np.ones(3), mapping)
    assert_allclose(diagonal, np.full(3, gain_m_s))  # per-axis, not normalised


def test_resting_device_gives_exactly_zero() -> None:
    mapping = JoystickMappingConfig()
    assert_allclose(joystick_velocity_in_world(np.zeros(3), mapping), np.zeros(3), atol=0.0)
    small = np.full(3, 0.5 * mapping.deadband)
    assert_allclose(joystick_velocity_in_world(small, mapping), np.zeros(3), atol=0.0)


def test_axes_permutation_and_sign() -> None:
    """Device x pushes world -y, device y pushes world +z, device z pushes world -x."""
    mapping = JoystickMappingConfig(gain_m_s=0.2, deadband=0.0, axes_in_world=("-y", "+z", "-x"))
    assert_allclose(joystick_velocity_in_world(np.array([1.0, 0.0, 0.0]), mapping), [0.0, -0.2, 0.0])
    assert_allclose(joystick_velocity_in_world(np.array([0.0, 1.0, 0.0]), mapping), [0.0, 0.0, 0.2])
    assert_allclose(joystick_velocity_in_world(np.array([0.0, 0.0, 0.5]), mapping), [-0.1, 0.0, 0.0])


ALL_AXES = [
    tuple(sign + axis for sign, axis in zip(signs, order, strict=True))
    for order in itertools.permutations("xyz")
    for signs in itertools.product("+-", repeat=3)
]


@pytest.mark.parametrize("axes", ALL_AXES)
def test_axes_matrix_is_a_signed_permutation(axes: tuple[str, str, str]) -> None:
    matrix = axes_matrix(axes)
    assert_allclose(matrix.T @ matrix, np.eye(3))
    assert set(np.abs(matrix).sum(axis=0)) == {1.0}
    for device_axis, world_axis in enumerate(axes):
        world_index = "xyz".index(world_axis[1])
        assert matrix[world_index, device_axis] == (1.0 if world_axis[0] == "+" else -1.0)


def test_identity_axes_are_the_identity() -> None:
    assert_allclose(axes_matrix(("+x", "+y", "+z")), np.eye(3))


@pytest.mark.parametrize("axes", [("+x", "+x", "+z"), ("x", "+y", "+z"), ("+x", "+y", "+w")])
def test_config_rejects_axes_that_are_not_a_signed_permutation(axes: tuple[str, str, str]) -> None:
    with pytest.raises(ValidationError):
        JoystickMappingConfig(axes_in_world=axes)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(deflections, deadbands, st.floats(0.01, 0.5))
def test_speed_per_axis_never_exceeds_the_gain(
    deflection: np.ndarray, deadband: float, gain_m_s: float
) -> None:
    mapping = JoystickMappingConfig(gain_m_s=gain_m_s, deadband=deadband, axes_in_world=("+z", "-x", "+y"))
    velocity = joystick_velocity_in_world(deflection, mapping)
    assert np.all(np.abs(velocity) <= gain_m_s * (1.0 + 1e-12))
