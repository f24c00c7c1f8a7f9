"""Kinematics of a simulated participant's thorax marker: rotations about a lumbar pivot, a little
stepping, and postural sway.

The paper chose the thorax because it "presents limited translation motions": the marker mostly
rotates (twist about the vertical, lean forward/back and sideways about the lower back), and the
participant may put one foot forward or back. These functions are pure: the posture is four numbers
(:class:`Posture`) and time enters only through the sway.

The simulated participant evaluates the marker pose and the tip Jacobian every 5 ms step, so
:class:`ThoraxKinematics` does it in plain float arithmetic on tuples (numpy's per-call overhead
on 3-vectors costs more than the arithmetic), with the stance's constants computed once;
:func:`marker_pose` (matrix products) is the reference it is tested against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.rotations import Mat3, RigidPose, Vec3, matrix_to_quat

Floats3 = tuple[float, float, float]
Floats4 = tuple[float, float, float, float]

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
        frequencies_hz = rng.uniform(0.1, 0.5, size=(4, 2))
        phases_rad = rng.uniform(0.0, 2.0 * np.pi, size=(4, 2))
        amplitudes = (amplitude_rad / 2.0, amplitude_rad / 2.0, amplitude_rad / 2.0, amplitude_m / 2.0)
        # Per degree of freedom: amplitude, and angular frequency [rad/s] and phase [rad] of each wave.
        self._waves = tuple(
            (
                amplitudes[i],
                2.0 * math.pi * float(frequencies_hz[i, 0]),
                float(phases_rad[i, 0]),
                2.0 * math.pi * float(frequencies_hz[i, 1]),
                float(phases_rad[i, 1]),
            )
            for i in range(4)
        )

    def values_at(self, t_s: float) -> Floats4:
        """The sway (yaw, pitch, roll [rad], step [m]) at time ``t_s`` [s]."""
        sin = math.sin
        (a0, w0, p0, v0, q0), (a1, w1, p1, v1, q1), (a2, w2, p2, v2, q2), (a3, w3, p3, v3, q3) = self._waves
        return (
            a0 * (sin(w0 * t_s + p0) + sin(v0 * t_s + q0)),
            a1 * (sin(w1 * t_s + p1) + sin(v1 * t_s + q1)),
            a2 * (sin(w2 * t_s + p2) + sin(v2 * t_s + q2)),
            a3 * (sin(w3 * t_s + p3) + sin(v3 * t_s + q3)),
        )

    def at(self, t_s: float) -> Posture:
        """The sway posture at time ``t_s`` [s]."""
        return Posture(*self.values_at(t_s))


def tip_jacobian(stance: Stance, posture: Posture, link_in_body: Vec3) -> np.ndarray:
    """3 x 4 Jacobian of the link tip position in W with respect to (yaw, pitch, roll, step).

    A participant's learned sense of how turning and leaning move the displayed point
    (:meth:`ThoraxKinematics.tip_jacobian`; :func:`tip_jacobian_numeric` is the finite-difference
    check).
    """
    link = (float(link_in_body[0]), float(link_in_body[1]), float(link_in_body[2]))
    kinematics = ThoraxKinematics(stance)
    return np.array(kinematics.tip_jacobian(posture.yaw_rad, posture.pitch_rad, posture.roll_rad, link))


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


def _rotate(rows: tuple[Floats3, Floats3, Floats3], v: Floats3) -> Floats3:
    """``rows @ v`` for a 3 x 3 matrix given by its rows."""
    (a, b, c), (d, e, f), (g, h, i) = rows
    x, y, z = v
    return a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z


class ThoraxKinematics:
    """:func:`marker_pose` and :func:`tip_jacobian` of one stance, in plain floats.

    Args:
        stance: where the participant stands (its rotation ``R0`` and pivot are kept as floats).
    """

    def __init__(self, stance: Stance) -> None:
        neutral = stance.neutral_marker_in_world
        r0 = neutral.rotation
        self._r0: tuple[Floats3, Floats3, Floats3] = tuple(  # type: ignore[assignment]
            (float(row[0]), float(row[1]), float(row[2])) for row in r0
        )
        pivot = neutral.position - r0[:, 2] * PIVOT_BELOW_MARKER_M
        self._pivot: Floats3 = (float(pivot[0]), float(pivot[1]), float(pivot[2]))
        self._forward: Floats3 = (self._r0[0][0], self._r0[1][0], self._r0[2][0])  # R0's x: the step
        x, y, z, w = (float(value) for value in matrix_to_quat(r0))
        self._quat0: Floats4 = (x, y, z, w)

    def marker(
        self, yaw_rad: float, pitch_rad: float, roll_rad: float, step_m: float
    ) -> tuple[Floats3, Floats4]:
        """Marker position in W [m] and orientation (quaternion x, y, z, w with w >= 0) of a posture.

        The orientation is ``q0 * qz(yaw) * qy(pitch) * qx(roll)``; the marker sits
        :data:`PIVOT_BELOW_MARKER_M` along its own z above the pivot, plus the step along R0's x.
        """
        cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
        cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
        cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
        # The closed form of qz * qy * qx (the relative rotation, body axes).
        bx = sr * cp * cy - cr * sp * sy
        by = cr * sp * cy + sr * cp * sy
        bz = cr * cp * sy - sr * sp * cy
        bw = cr * cp * cy + sr * sp * sy
        ax, ay, az, aw = self._quat0
        x = aw * bx + ax * bw + ay * bz - az * by
        y = aw * by - ax * bz + ay * bw + az * bx
        z = aw * bz + ax * by - ay * bx + az * bw
        w = aw * bw - ax * bx - ay * by - az * bz
        if w < 0.0:
            x, y, z, w = -x, -y, -z, -w
        # The marker's own z axis in W (third column of the rotation of the quaternion).
        lever = PIVOT_BELOW_MARKER_M
        (px, py, pz), (fx, fy, fz) = self._pivot, self._forward
        position = (
            px + lever * 2.0 * (x * z + w * y) + step_m * fx,
            py + lever * 2.0 * (y * z - w * x) + step_m * fy,
            pz + lever * (1.0 - 2.0 * (x * x + y * y)) + step_m * fz,
        )
        return position, (x, y, z, w)

    def tip_jacobian(
        self, yaw_rad: float, pitch_rad: float, roll_rad: float, link_in_body: Floats3
    ) -> tuple[Floats4, Floats4, Floats4]:
        """Rows of the 3 x 4 Jacobian of the link tip in W with respect to (yaw, pitch, roll, step).

        The tip is ``pivot + R0 Rz(yaw) Ry(pitch) Rx(roll) (m + l) + R0 (step, 0, 0)`` with ``m``
        the marker above the pivot and ``l`` the link, both in body axes. Each angle turns the
        lever ``u = Rrel (m + l)`` about its own axis in body axes (z; ``Rz y``; ``Rz Ry x``), so
        its column is ``R0 (axis x u)``; the step's column is R0's x.
        """
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
        cr, sr = math.cos(roll_rad), math.sin(roll_rad)
        lx, ly, lz = link_in_body
        lz += PIVOT_BELOW_MARKER_M
        # u = Rz(yaw) Ry(pitch) Rx(roll) (m + l), the rows of posture_rotation.
        ux = cy * cp * lx + (cy * sp * sr - sy * cr) * ly + (cy * sp * cr + sy * sr) * lz
        uy = sy * cp * lx + (sy * sp * sr + cy * cr) * ly + (sy * sp * cr - cy * sr) * lz
        uz = -sp * lx + cp * sr * ly + cp * cr * lz
        # Axes of yaw (0, 0, 1), pitch (-sy, cy, 0) and roll (cy cp, sy cp, -sp), crossed with u.
        r0 = self._r0
        yaw = _rotate(r0, (-uy, ux, 0.0))
        pitch = _rotate(r0, (cy * uz, sy * uz, -sy * uy - cy * ux))
        ax, ay, az = cy * cp, sy * cp, -sp
        roll = _rotate(r0, (ay * uz - az * uy, az * ux - ax * uz, ax * uy - ay * ux))
        fx, fy, fz = self._forward
        return (
            (yaw[0], pitch[0], roll[0], fx),
            (yaw[1], pitch[1], roll[1], fy),
            (yaw[2], pitch[2], roll[2], fz),
        )
