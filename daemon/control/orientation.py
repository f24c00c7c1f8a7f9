"""The effector's desired orientation beyond the paper's: held, turned by the joystick, or by the body.

The paper holds the orientation of t0 (Eq. 2: ``R* = R_{W -> E}(t0)``). ``control.orientation.source``
adds two drivers, each a pure function of this module (the link controller keeps their state):

- ``joystick`` (velocity): the SpaceMouse's rotations, mapped to an angular velocity ``w`` in W
  [rad/s] (``daemon.sense``), turn the desired orientation by the exponential map,
  ``R*(t + dt) = exp([w dt]x) R*(t)`` (:func:`joystick_orientation_step`); a zero ``w`` is the held
  orientation, bit for bit.
- ``body`` (position): the body's rotation since t0, ``R_delta = R_body(t) R_body(t0)^T`` (in W),
  applied to the effector's orientation at t0, ``R*(t) = exp(g log R_delta) R_E(t0)``
  (:func:`body_orientation`); the gain ``g`` is the fraction of the rotation vector applied (1: the
  effector turns as the body does, 0: held).

Both are capped by :func:`limit_lead`: the desired orientation never leads the effector's by more
than ``control.orientation.lead_limit_deg``. The servo turns the effector at ``k`` times the error,
so a joystick held twisted would otherwise wind the desired orientation up without bound, and past
pi of error the servo's shortest way round flips direction.

Frames: every rotation maps its frame into W (``R_a_in_world``), angular velocities are in W.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.rotations import (
    Mat3,
    Vec3,
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_quat,
    norm,
    quat_to_matrix,
)
from common.vocabulary import OrientationSource


@dataclass(frozen=True, slots=True)
class OrientationView:
    """What turns the desired orientation, for the state message.

    Attributes:
        source: ``joystick`` or ``body`` (``held`` has no view).
        desired_rotation_in_world: ``R*`` of the last armed tick (the arm's orientation before one).
        angular_velocity_in_world: the joystick's angular velocity applied this tick [rad/s]
            (zero while not armed and in ``body``).
        lead_limited: the desired orientation was capped at the lead limit this tick.
    """

    source: OrientationSource
    desired_rotation_in_world: Mat3
    angular_velocity_in_world: np.ndarray
    lead_limited: bool


def orthonormalized(rotation: Mat3) -> Mat3:
    """The rotation matrix nearest ``rotation`` by its quaternion (rounding drift removed).

    A desired orientation integrated over a session (tens of thousands of steps) accumulates rounding
    in its nine entries; through the unit quaternion it is a rotation again, to rounding, every step.
    """
    return quat_to_matrix(matrix_to_quat(rotation))


def joystick_orientation_step(
    desired_rotation_in_world: Mat3, angular_velocity_in_world: Vec3, dt_s: float
) -> Mat3:
    """The desired orientation after ``dt_s`` of the joystick's angular velocity (velocity control).

    Args:
        desired_rotation_in_world: ``R*(t)``, the desired effector orientation in W.
        angular_velocity_in_world: ``w`` in W [rad/s], shape (3,): zero holds the orientation.
        dt_s: the step [s], >= 0.

    Returns:
        ``exp([w dt]x) R*(t)``, orthonormal to rounding; ``R*(t)`` itself (a copy) when ``w dt`` is zero.
    """
    rotation_vector = np.asarray(angular_velocity_in_world, dtype=np.float64) * dt_s
    if not rotation_vector.any():
        return np.array(desired_rotation_in_world, dtype=np.float64)  # held: the same bits
    return orthonormalized(axis_angle_to_matrix(rotation_vector) @ desired_rotation_in_world)


def body_rotation_since(rotation_body_t0_in_world: Mat3, rotation_body_in_world: Mat3) -> Mat3:
    """``R_delta = R_body(t) R_body(t0)^T``: the body's rotation since t0, expressed in W."""
    return np.asarray(rotation_body_in_world @ rotation_body_t0_in_world.T, dtype=np.float64)


def body_orientation(
    rotation_effector_t0_in_world: Mat3,
    rotation_body_t0_in_world: Mat3,
    rotation_body_in_world: Mat3,
    gain: float,
) -> Mat3:
    """The desired orientation of body mode: the body's rotation since t0 applied to the effector's.

    Args:
        rotation_effector_t0_in_world: ``R_E(t0)``, the desired orientation at t0 (the arm's, or where
            a re-anchoring left it).
        rotation_body_t0_in_world: ``R_body(t0)``.
        rotation_body_in_world: ``R_body(t)``.
        gain: fraction of the rotation vector of ``R_delta`` applied, in [0, 2] (1: exactly the body's).

    Returns:
        ``exp(gain log R_delta) R_E(t0)``: ``R_E(t0)`` for a still body or a zero gain, ``R_delta R_E(t0)``
        for a gain of 1 (a yaw of the body by theta yaws the effector by theta, about the same W axis).
    """
    delta = body_rotation_since(rotation_body_t0_in_world, rotation_body_in_world)
    if gain == 1.0:
        turned = delta @ rotation_effector_t0_in_world
    else:
        rotation_vector = gain * matrix_to_axis_angle(delta)
        if not rotation_vector.any():
            return np.array(rotation_effector_t0_in_world, dtype=np.float64)
        turned = axis_angle_to_matrix(rotation_vector) @ rotation_effector_t0_in_world
    return orthonormalized(turned)


def angle_between(rotation_a: Mat3, rotation_b: Mat3) -> float:
    """The geodesic angle of ``rotation_a rotation_b^T`` [rad], in [0, pi]."""
    return norm(matrix_to_axis_angle(rotation_a @ rotation_b.T))


def limit_lead(
    desired_rotation_in_world: Mat3, effector_rotation_in_world: Mat3, lead_limit_rad: float
) -> tuple[Mat3, bool]:
    """The desired orientation, brought back along the geodesic to at most ``lead_limit_rad`` from
    the effector's (the same axis of error, the angle capped).

    Returns:
        (the orientation, whether it was capped). Within the limit: ``desired_rotation_in_world`` itself.
    """
    error = matrix_to_axis_angle(desired_rotation_in_world @ effector_rotation_in_world.T)
    angle = norm(error)
    if not angle > lead_limit_rad:
        return desired_rotation_in_world, False
    capped = axis_angle_to_matrix(error * (lead_limit_rad / angle)) @ effector_rotation_in_world
    return orthonormalized(capped), True
