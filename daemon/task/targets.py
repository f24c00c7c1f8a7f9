"""The paper's targets: a center point and points spread on a sphere around it.

"Each of the 7 trials consisted of reaching 30 targets, 15 of them being the same central point, 15
others spread on a 15 cm radius sphere following the Fibonacci distribution. [...] The target
alternated between the central point and the surface of the sphere, creating 15 back and forth
trajectories." The trial starts with the effector at the center, so the sequence is sphere point 0,
center, sphere point 1, center, ...
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from common.rotations import Vec3

GOLDEN_ANGLE_RAD = np.pi * (3.0 - np.sqrt(5.0))


def fibonacci_sphere(count: int) -> NDArray[np.float64]:
    """``count`` nearly uniform unit vectors (Fibonacci lattice), shape (count, 3)."""
    if count < 1:
        raise ValueError("count must be >= 1")
    index = np.arange(count, dtype=np.float64)
    z = 1.0 - 2.0 * (index + 0.5) / count
    radius = np.sqrt(1.0 - z * z)
    azimuth = GOLDEN_ANGLE_RAD * index
    return np.column_stack([radius * np.cos(azimuth), radius * np.sin(azimuth), z])


def trial_targets(center_in_world: Vec3, radius_m: float, sphere_count: int) -> NDArray[np.float64]:
    """The trial's target positions in W [m], in order: sphere, center, sphere, center, ...

    Returns:
        Array of shape (2 * sphere_count, 3).
    """
    center = np.asarray(center_in_world, dtype=np.float64)
    sphere = center + radius_m * fibonacci_sphere(sphere_count)
    targets = np.empty((2 * sphere_count, 3))
    targets[0::2] = sphere
    targets[1::2] = center
    return targets
