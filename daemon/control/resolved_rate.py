"""Resolved-rate servo: effector twist proportional to the pose error, joint velocities by a damped
pseudo-inverse of the Jacobian, then uniform scaling under the speed limits.

The paper servos the effector with "a simple resolved rate controller imposing an end-effector
velocity proportional to the error" with k = 0.5 1/s. With a still target the closed loop is
``de/dt = -k J J^T (J J^T + lambda^2 I)^-1 e``, which goes to zero as long as J has full row rank:
null steady-state error. Scaling every joint by the same factor keeps the direction of the twist.

Pure functions: the Jacobian, the poses and the limits are inputs.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from common.arrays import FloatArray
from common.linalg import solve_vector
from common.rotations import Mat3, RigidPose, Vec3, matrix_to_axis_angle, norm


@dataclass(frozen=True)
class ServoLimits:
    """Caps applied to the servo output.

    Attributes:
        joint_speed_rad_s: per-joint speed cap [rad/s], shape (n,).
        linear_speed_m_s: cap on the effector's linear speed [m/s].
        angular_speed_rad_s: cap on the effector's angular speed [rad/s].
        lower_limits_rad / upper_limits_rad: joint position limits (+-inf for continuous joints) [rad].
        joint_limit_margin_rad: distance from a limit at which motion toward it stops [rad].
        lower_band_rad / upper_band_rad: where that margin begins (limit +- margin) [rad], derived.
    """

    joint_speed_rad_s: FloatArray
    linear_speed_m_s: float
    angular_speed_rad_s: float
    lower_limits_rad: FloatArray
    upper_limits_rad: FloatArray
    joint_limit_margin_rad: float
    lower_band_rad: FloatArray = field(init=False, repr=False)
    upper_band_rad: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # The same sums the servo made every tick, made once.
        object.__setattr__(self, "lower_band_rad", self.lower_limits_rad + self.joint_limit_margin_rad)
        object.__setattr__(self, "upper_band_rad", self.upper_limits_rad - self.joint_limit_margin_rad)


class ServoOutput(NamedTuple):
    """Attributes:
    joint_velocities_rad_s: the command [rad/s].
    twist_in_world: the twist asked of the effector before scaling (linear [m/s], angular [rad/s]).
    scale: the uniform factor the limits applied, in (0, 1].
    """

    joint_velocities_rad_s: FloatArray
    twist_in_world: FloatArray
    scale: float


def pose_error_twist(
    effector_pose_in_world: RigidPose,
    desired_position_in_world: Vec3,
    desired_rotation_in_world: Mat3,
    gain_per_s: float,
) -> FloatArray:
    """Twist ``k [x* - x ; log(R* R^T)]``: linear [m/s] then angular [rad/s], both in W."""
    twist = np.empty(6)
    twist[:3] = desired_position_in_world - effector_pose_in_world.position
    twist[3:] = matrix_to_axis_angle(desired_rotation_in_world @ effector_pose_in_world.rotation.T)
    twist *= gain_per_s
    return twist


@functools.lru_cache(maxsize=8)
def _damped_identity(rows: int, damping: float) -> FloatArray:
    """``damping^2 I`` (read-only), made once per size and damping: it is the same every tick."""
    matrix = (damping**2) * np.eye(rows)
    matrix.setflags(write=False)
    return matrix


def damped_least_squares(jacobian: FloatArray, twist: FloatArray, damping: float) -> FloatArray:
    """Joint velocities ``J^T (J J^T + damping^2 I)^-1 twist`` (minimum norm, bounded near singularities)."""
    rows = jacobian.shape[0]
    gram = jacobian @ jacobian.T + _damped_identity(rows, damping)
    return np.asarray(jacobian.T @ solve_vector(gram, twist), dtype=np.float64)


def clamp_at_joint_limits(
    jacobian: FloatArray,
    twist: FloatArray,
    damping: float,
    joint_positions_rad: FloatArray,
    lower_limits_rad: FloatArray,
    upper_limits_rad: FloatArray,
    margin_rad: float,
) -> FloatArray:
    """Damped least squares that never drives a joint further into its limit margin.

    A joint within ``margin_rad`` of a limit whose solution moves it toward that limit is frozen
    (its Jacobian column removed) and the rest is solved again: the redundant joints take over, and
    motion away from the limit stays allowed. At most one pass per joint.
    """
    return _clamp_in_bands(
        jacobian,
        twist,
        damping,
        joint_positions_rad,
        lower_limits_rad + margin_rad,
        upper_limits_rad - margin_rad,
    )


def _clamp_in_bands(
    jacobian: FloatArray,
    twist: FloatArray,
    damping: float,
    joint_positions_rad: FloatArray,
    lower_band_rad: FloatArray,
    upper_band_rad: FloatArray,
) -> FloatArray:
    velocities = damped_least_squares(jacobian, twist, damping)
    at_lower = joint_positions_rad <= lower_band_rad
    at_upper = joint_positions_rad >= upper_band_rad
    if not (at_lower | at_upper).any():
        return velocities  # no joint in a margin: nothing to freeze
    active = np.ones(jacobian.shape[1], dtype=bool)
    for _ in range(jacobian.shape[1]):
        blocked = active & ((at_lower & (velocities < 0.0)) | (at_upper & (velocities > 0.0)))
        if not blocked.any():
            break
        active &= ~blocked
        velocities = np.zeros(jacobian.shape[1])
        if active.any():
            velocities[active] = damped_least_squares(jacobian[:, active], twist, damping)
    return velocities


def limit_scale(joint_velocities_rad_s: FloatArray, jacobian: FloatArray, limits: ServoLimits) -> float:
    """The largest factor in (0, 1] that brings every joint and Cartesian speed under its cap."""
    scale = 1.0
    # The caps are finite and > 0 (OutputLimits checks them): no division by zero to silence here.
    joint_ratio = np.abs(joint_velocities_rad_s) / limits.joint_speed_rad_s
    worst_joint = float(joint_ratio.max()) if joint_ratio.size else 0.0
    if worst_joint > 1.0:
        scale = min(scale, 1.0 / worst_joint)
    effector_twist = jacobian @ joint_velocities_rad_s
    linear = norm(effector_twist[:3])
    angular = norm(effector_twist[3:])
    if linear > limits.linear_speed_m_s:
        scale = min(scale, limits.linear_speed_m_s / linear)
    if angular > limits.angular_speed_rad_s:
        scale = min(scale, limits.angular_speed_rad_s / angular)
    return scale


def resolved_rate(
    effector_pose_in_world: RigidPose,
    jacobian: FloatArray,
    desired_position_in_world: Vec3,
    desired_rotation_in_world: Mat3,
    gain_per_s: float,
    damping: float,
    limits: ServoLimits,
    joint_positions_rad: FloatArray | None = None,
) -> ServoOutput:
    """One servo step: pose error -> twist -> joint velocities -> scaled under the limits.

    With ``joint_positions_rad`` given, joints at their limit margin are clamped
    (:func:`clamp_at_joint_limits`); without, the plain damped pseudo-inverse is used.
    """
    twist = pose_error_twist(
        effector_pose_in_world, desired_position_in_world, desired_rotation_in_world, gain_per_s
    )
    if joint_positions_rad is None:
        velocities = damped_least_squares(jacobian, twist, damping)
    else:
        velocities = _clamp_in_bands(
            jacobian, twist, damping, joint_positions_rad, limits.lower_band_rad, limits.upper_band_rad
        )
    scale = limit_scale(velocities, jacobian, limits)
    return ServoOutput(velocities * scale, twist, scale)
