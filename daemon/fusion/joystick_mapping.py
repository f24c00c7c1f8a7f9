"""From a joystick's deflection in device axes to the velocity ``v_J`` in the world frame W.

The paper lets every participant choose the sensitivity (the speed at full deflection); a deadband
keeps the resting device at exactly zero; the device axes are mapped to W by a signed permutation.
"""

from __future__ import annotations

import numpy as np

from daemon.config.models import JoystickMappingConfig
from daemon.geometry.rotations import Mat3, Vec3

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


def joystick_velocity_in_world(deflection: Vec3, mapping: JoystickMappingConfig) -> Vec3:
    """Velocity of the desired point in W [m/s] for a device deflection (unitless, about -1..1)."""
    shaped = apply_deadband(deflection, mapping.deadband)
    return np.asarray(mapping.gain_m_s * (axes_matrix(mapping.axes_in_world) @ shaped), dtype=np.float64)
