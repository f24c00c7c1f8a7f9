"""From a joystick's deflection in device axes to the velocity ``v_J`` in the world frame W.

The paper lets every participant choose the sensitivity (the speed at full deflection); a deadband
keeps the resting device at exactly zero; the device axes are mapped to W by a signed permutation.

The cap's rotations (``control.orientation.source: joystick``) go through the same deadband and the
same signed permutation, with their own gain [rad/s at full twist]: a twist about the device axis
that a push moves along ``+y`` of W turns the effector about ``+y`` of W
(:func:`joystick_angular_velocity_in_world`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from pydantic import Field, field_validator

from common.arrays import FloatArray
from common.config_base import StrictModel
from common.rotations import Mat3, Vec3

SIGNED_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


class JoystickMappingConfig(StrictModel):
    """From device deflection (about -1..1 per axis) to a velocity in W."""

    gain_m_s: float = Field(
        0.2, gt=0.0, le=0.5, description="speed of the desired point at full deflection [m/s]"
    )
    deadband: float = Field(0.08, ge=0.0, lt=0.5, description="deflection below this is zero [fraction]")
    axes_in_world: tuple[str, str, str] = Field(
        ("+x", "+y", "+z"), description="world axis of the device's x, y and z, each one of +x -x +y -y +z -z"
    )

    @field_validator("axes_in_world")
    @classmethod
    def _axes_are_a_signed_permutation(cls, axes: tuple[str, str, str]) -> tuple[str, str, str]:
        for axis in axes:
            if axis not in SIGNED_AXES:
                raise ValueError(f"{axis!r} is not one of {' '.join(SIGNED_AXES)}")
        if len({axis[1] for axis in axes}) != 3:
            raise ValueError(f"{list(axes)} must name each of x, y and z once")
        return axes


_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def axes_matrix(axes_in_world: tuple[str, str, str]) -> Mat3:
    """Matrix A with ``v_world = A v_device``: column i is the world axis of device axis i.

    Args:
        axes_in_world: for device x, y, z, a signed world axis such as ``"+x"`` or ``"-y"``.
    """
    matrix = np.zeros((3, 3))
    for device_axis, world_axis in enumerate(axes_in_world):
        sign = 1.0 if world_axis[0] == "+" else -1.0
        matrix[_AXIS_INDEX[world_axis[1]], device_axis] = sign
    return matrix


def apply_deadband(deflection: Vec3, deadband: float) -> Vec3:
    """Zero inside the deadband, then rescaled so that full deflection still gives 1 (no step at the edge).

    Args:
        deflection: per-axis deflection, clipped to [-1, 1].
        deadband: fraction of full scale below which an axis reads zero, in [0, 1).
    """
    clipped = np.clip(np.asarray(deflection, dtype=np.float64), -1.0, 1.0)
    magnitude = np.maximum(np.abs(clipped) - deadband, 0.0) / (1.0 - deadband)
    return np.asarray(np.sign(clipped) * magnitude, dtype=np.float64)


def at_rest(deflection: FloatArray, deadband: float) -> bool:
    """The one rule for "the joystick is at rest": every axis at most ``deadband`` from zero.

    ``<=`` so that a zero deadband still has a rest (exact zero), like the mapping's deadband, which
    turns the same values into a zero velocity. The guard and the SpaceMouse adapter's ``stuck``
    health both use it: a small leftover value inside the deadband is rest, not a stuck device.

    Args:
        deflection: per-axis deflection [full scale].
        deadband: ``inputs.joystick_mapping.deadband`` [full scale].
    """
    return values_at_rest(np.asarray(deflection, dtype=np.float64).tolist(), deadband)


def values_at_rest(deflection: Iterable[float], deadband: float) -> bool:
    """:func:`at_rest` for a deflection given as Python floats (the guard's, per sample): the same
    comparison per axis, without the numpy calls that cost more than it on three values."""
    for value in deflection:  # noqa: SIM110 (a loop: cheaper than all() over a generator)
        if not abs(value) <= deadband:
            return False
    return True


def joystick_velocity_in_world(deflection: Vec3, mapping: JoystickMappingConfig) -> Vec3:
    """Velocity of the desired point in W [m/s] for a device deflection (unitless, about -1..1)."""
    shaped = apply_deadband(deflection, mapping.deadband)
    return np.asarray(mapping.gain_m_s * (axes_matrix(mapping.axes_in_world) @ shaped), dtype=np.float64)


def joystick_velocity_from_floats(
    deflection: Sequence[float], mapping: JoystickMappingConfig
) -> tuple[float, float, float]:
    """:func:`joystick_velocity_in_world` on Python floats, equal to it to the last bit for every
    finite deflection (the guard's are): the same clip, deadband and rescaling per axis, and the
    signed permutation as the matrix product numpy computes (exact products by 0 and +-1 summed
    onto +0.0, which is also what turns a product's -0.0 into +0.0 as numpy's matmul does).

    Args:
        deflection: the three device axes' deflections (finite) [full scale].
        mapping: the deadband, gain [m/s] and axes.
    """
    return _mapped_from_floats(deflection, mapping.deadband, mapping.axes_in_world, mapping.gain_m_s)


def joystick_angular_velocity_in_world(
    rotation_deflection: Sequence[float], mapping: JoystickMappingConfig, gain_rad_s: float
) -> tuple[float, float, float]:
    """Angular velocity of the desired orientation in W [rad/s] for the cap's rotation deflection
    (right-handed about the device axes, about -1..1): the translation's deadband and axes, and
    ``gain_rad_s`` (``control.orientation.joystick_gain_rad_s``) at full twist.

    Args:
        rotation_deflection: the three device axes' rotation deflections (finite) [full scale].
        mapping: the deadband and axes (its translation gain is not used).
        gain_rad_s: angular speed at full twist [rad/s].
    """
    return _mapped_from_floats(rotation_deflection, mapping.deadband, mapping.axes_in_world, gain_rad_s)


def _mapped_from_floats(
    deflection: Sequence[float], deadband: float, axes_in_world: tuple[str, str, str], gain: float
) -> tuple[float, float, float]:
    scale = 1.0 - deadband
    shaped: list[float] = []
    for value in deflection:
        clipped = min(max(value, -1.0), 1.0)
        magnitude = abs(clipped) - deadband
        magnitude = (magnitude if magnitude >= 0.0 else 0.0) / scale  # np.maximum's choice at a tie
        sign = 1.0 if clipped > 0.0 else -1.0 if clipped < 0.0 else 0.0
        shaped.append(sign * magnitude)
    s0, s1, s2 = shaped
    r0, r1, r2 = _axes_rows(axes_in_world)
    return (
        gain * (0.0 + r0[0] * s0 + r0[1] * s1 + r0[2] * s2),
        gain * (0.0 + r1[0] * s0 + r1[1] * s1 + r1[2] * s2),
        gain * (0.0 + r2[0] * s0 + r2[1] * s1 + r2[2] * s2),
    )


_ROWS_BY_AXES: dict[tuple[str, str, str], list[list[float]]] = {}


def _axes_rows(axes_in_world: tuple[str, str, str]) -> list[list[float]]:
    # At most 48 signed permutations: the cache stays small.
    rows = _ROWS_BY_AXES.get(axes_in_world)
    if rows is None:
        rows = _ROWS_BY_AXES[axes_in_world] = axes_matrix(axes_in_world).tolist()
    return rows
