"""Kinematics of a simulated participant's thorax marker: rotations about a lumbar pivot, a little
stepping, and postural sway.

The paper chose the thorax because it "presents limited translation motions": the marker mostly
rotates (twist about the vertical, lean forward/back and sideways about the lower back), and the
participant may put one foot forward or back. These functions are pure: the posture is four numbers
(:class:`Posture`) and time enters only through the sway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.rotations import Mat3, RigidPose, Vec3

PIVOT_BELOW_MARKER_M = 0.35  # lumbar pivot to sternum marker, a typical adult trunk


@dataclass(frozen=True, slots=True)
class Posture:
    """Trunk posture relative to the neutral stance.

    Attributes:
        yaw_rad: twist about the vertical axis (positive: to the left).
        pitch_rad: lean about the body's left axis (positive: forward, down).
        roll_rad: lean about the body's forward axis (positive: to the right, down on the right).
        step_m: translation of the whole body along the neutral forward axis [m].
    """

    yaw_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    step_m: float = 0.0

    def as_array(self) -> Vec3:
        return np.array([self.yaw_rad, self.pitch_rad, self.roll_rad, self.step_m])

    @staticmethod
    def from_array(values: Vec3) -> Posture:
        return Posture(float(values[0]), float(values[1]), float(values[2]), float(values[3]))


@dataclass(frozen=True, slots=True)
class Stance:
    """Where the participant stands: the neutral marker pose in W (x forward, y left, z up)."""

    neutral_marker_in_world: RigidPose

    @staticmethod
    def facing(marker_position_in_world: Vec3, point_in_world: Vec3) -> Stance:
        """A stance at ``marker_position_in_world``, upright, facing ``point_in_world`` horizontally."""
        forward = np.array(point_in_world, dtype=np.float64) - marker_position_in_world
        forward[2] = 0.0
        norm = float(np.linalg.norm(forward))
        forward = forward / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
        up = np.array([0.0, 0.0, 1.0])
        left = np.cross(up, forward)
        rotation: Mat3 = np.column_stack([forward, left, up])
        return Stance(RigidPose(np.array(marker_position_in_world, dtype=np.float64), rotation))


def posture_rotation(posture: Posture) -> Mat3:
    """Rotation of the trunk relative to neutral, in body axes: yaw, then pitch, then roll.

    Closed form of ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (the operator evaluates it thousands of times
    per simulated second).
    """
    cy, sy = math.cos(posture.yaw_rad), math.sin(posture.yaw_rad)
    cp, sp = math.cos(posture.pitch_rad), math.sin(posture.pitch_rad)
    cr, sr = math.cos(posture.roll_rad), math.sin(posture.roll_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def marker_pose(stance: Stance, posture: Posture, sway: Posture | None = None) -> RigidPose:
    """Pose of the thorax marker in W for a posture (plus an optional sway posture on top)."""
    total = posture if sway is None else Posture.from_array(posture.as_array() + sway.as_array())
    neutral = stance.neutral_marker_in_world
    relative = posture_rotation(total)
    # Rotate about the pivot below the marker: p = pivot + R0 Rrel R0^T (marker - pivot).
    marker_above_pivot_in_body = np.array([0.0, 0.0, PIVOT_BELOW_MARKER_M])
    pivot = neutral.position - neutral.rotation @ marker_above_pivot_in_body
    position = pivot + neutral.rotation @ (relative @ marker_above_pivot_in_body)
    position = position + neutral.rotation @ np.array([total.step_m, 0.0, 0.0])
    return RigidPose(np.asarray(position, dtype=np.float64), neutral.rotation @ relative)


class Sway:
    """Quiet-standing sway: a sum of slow sinusoids per degree of freedom, seeded.

    Args:
        rng: the random generator (phases and frequencies are drawn once).
        amplitude_rad: angular amplitude of each rotation [rad].
        amplitude_m: amplitude of the forward translation [m].
    """

    def __init__(self, rng: np.random.Generator, amplitude_rad: float, amplitude_m: float) -> None:
        self._frequencies_hz = rng.uniform(0.1, 0.5, size=(4, 2))
        self._phases_rad = rng.uniform(0.0, 2.0 * np.pi, size=(4, 2))
        self._amplitudes = np.array([amplitude_rad, amplitude_rad, amplitude_rad, amplitude_m]) / 2.0

    def at(self, t_s: float) -> Posture:
        """The sway posture at time ``t_s`` [s]."""
        waves = np.sin(2.0 * np.pi * self._frequencies_hz * t_s + self._phases_rad).sum(axis=1)
        return Posture.from_array(waves * self._amplitudes)


def tip_jacobian(stance: Stance, posture: Posture, link_in_body: Vec3) -> np.ndarray:
    """3 x 4 Jacobian of the link tip position in W with respect to (yaw, pitch, roll, step).

    A participant's learned sense of how turning and leaning move the displayed point. In closed
    form: the tip is ``pivot + R0 Rz(yaw) Ry(pitch) Rx(roll) (m + l) + R0 (step, 0, 0)`` with ``m``
    the marker above the pivot and ``l`` the link, both in body axes, so each angle's column is
    ``R0`` times the rotation with that factor differentiated, applied to ``m + l``
    (:func:`tip_jacobian_numeric` is the finite-difference check).
    """
    cy, sy = math.cos(posture.yaw_rad), math.sin(posture.yaw_rad)
    cp, sp = math.cos(posture.pitch_rad), math.sin(posture.pitch_rad)
    cr, sr = math.cos(posture.roll_rad), math.sin(posture.roll_rad)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    d_rz = np.array([[-sy, -cy, 0.0], [cy, -sy, 0.0], [0.0, 0.0, 0.0]])
    d_ry = np.array([[-sp, 0.0, cp], [0.0, 0.0, 0.0], [-cp, 0.0, -sp]])
    d_rx = np.array([[0.0, 0.0, 0.0], [0.0, -sr, -cr], [0.0, cr, -sr]])
    lever_in_body = np.array([0.0, 0.0, PIVOT_BELOW_MARKER_M]) + np.asarray(link_in_body, dtype=np.float64)
    r0 = stance.neutral_marker_in_world.rotation
    columns = (
        r0 @ (d_rz @ (ry @ (rx @ lever_in_body))),
        r0 @ (rz @ (d_ry @ (rx @ lever_in_body))),
        r0 @ (rz @ (ry @ (d_rx @ lever_in_body))),
        r0[:, 0],
    )
    return np.column_stack(columns)


def tip_jacobian_numeric(
    stance: Stance, posture: Posture, link_in_body: Vec3, step: float = 1e-5
) -> np.ndarray:
    """:func:`tip_jacobian` by central finite differences of :func:`marker_pose` (for tests)."""
    base = posture.as_array()
    columns = []
    for i in range(4):
        delta = np.zeros(4)
        delta[i] = step
        plus = marker_pose(stance, Posture.from_array(base + delta)).transform_point(link_in_body)
        minus = marker_pose(stance, Posture.from_array(base - delta)).transform_point(link_in_body)
        columns.append((plus - minus) / (2.0 * step))
    return np.column_stack(columns)
