"""Random body trajectories and joystick sequences for the virtual link's property tests.

A body trajectory is small random increments of rotation and position per step, as a tracked thorax
moves between two samples; the joystick sequence is random velocities of the same length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from common.rotations import RigidPose, axis_angle_to_matrix

ROTATION_STEP_RAD = 0.03  # largest rotation increment per axis between two body samples
POSITION_STEP_M = 0.01  # largest translation increment per axis between two body samples


@dataclass(frozen=True)
class Scenario:
    """A body trajectory, a joystick sequence of the same length, a step and the effector at t0."""

    poses: list[RigidPose]
    velocities_in_world: np.ndarray  # (n, 3) [m/s]
    dt_s: float
    start_position_in_world: np.ndarray


def _trajectory(start: RigidPose, increments: np.ndarray) -> list[RigidPose]:
    poses = []
    rotation, position = start.rotation, start.position
    for increment in increments:
        rotation = rotation @ axis_angle_to_matrix(ROTATION_STEP_RAD * increment[:3])
        position = position + POSITION_STEP_M * increment[3:]
        poses.append(RigidPose(position.copy(), rotation.copy()))
    return poses


unit = st.floats(-1.0, 1.0, allow_nan=False)
start_poses = st.builds(
    lambda position, rotation_vector: RigidPose(position, axis_angle_to_matrix(rotation_vector)),
    arrays(np.float64, (3,), elements=st.floats(-2.0, 2.0)),
    arrays(np.float64, (3,), elements=st.floats(-1.8, 1.8)),
)


@st.composite
def scenarios(draw: st.DrawFn, still_body: bool = False, resting_joystick: bool = False) -> Scenario:
    steps = draw(st.integers(2, 80))
    start = draw(start_poses)
    if still_body:
        poses = [start] * steps
    else:
        poses = _trajectory(start, draw(arrays(np.float64, (steps, 6), elements=unit)))
    if resting_joystick:
        velocities = np.zeros((steps, 3))
    else:
        velocities = 0.3 * draw(arrays(np.float64, (steps, 3), elements=unit))
    dt_s = draw(st.floats(0.001, 0.05))
    effector = draw(arrays(np.float64, (3,), elements=st.floats(-1.0, 1.0)))
    return Scenario(poses, velocities, dt_s, effector)
