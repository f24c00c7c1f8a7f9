"""The paper's metrics ("Metrics"), as small pure functions of what a recording holds.

Frames. W is the world frame. E_H is the body marker's frame, as the daemon receives it
(``body_pose_in_world``: its origin in W and the quaternion of its axes in W, so ``R_{W->H}`` maps
E_H coordinates to W ones and its transpose ``R_{H->W}`` maps W coordinates to E_H ones, the
paper's ``R_{E_H -> W}``). The daemon uses the marker's axes as they come from the tracker: the
paper's convention, which the loopback participant follows, is X forward (the trunk forward and
backward), Y to the left (sideways), Z up. A lab's Motive rigid body must be defined with its axes
so (or its ``X``, ``Y``, ``Z`` columns are the marker's own axes, whatever they point at).

- **Completion time** of a target: ``tf - t0`` [s], from its appearance to its validation.
- **Total body displacement** (TBD): the marker's displacement ``T_{E_H(t0) -> E_H(tf)}`` in E_H(t0):
  ``|R0^T (p_f - p_0)|`` per axis [m] and ``|angleaxis(R0^T R_f)|`` per component [rad] (the axis times
  the geodesic angle in [0, pi]).
- **Control distribution** (dual mode), per axis of E_H(t0): ``delta_J(t) = x_{H->E*}(t) - x_{H->E*}(t0)``,
  ``delta(t) = R0^T (x_{W->E*}(t) - x_{W->E*}(t0))``, ``delta_B = delta - delta_J``, and
  ``b = delta_B / delta(tf)``, ``j = delta_J / delta(tf)``; an axis with ``|delta(tf)| < 2 cm`` (the
  task's tolerance) is left out (NaN) for that target.
- **Control distribution** (mixed mode, beyond the paper), the same shares with the joystick's part
  the travel its applied velocity gave the desired point since t0, in E_H(t0):
  ``delta_J(t) = R0^T sum(v_J dt)`` (the link is re-shaped to the point each tick in this mode, so its
  change is not the joystick's), ``delta_B = delta - delta_J``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

MIN_AXIS_DISPLACEMENT_M = 0.02  # the paper's 2 cm rule: axes that moved less are left out


def completion_time_s(t0_s: float, tf_s: float) -> float:
    """From the target's appearance ``t0_s`` to its validation ``tf_s`` [s]."""
    return tf_s - t0_s


def rotation_matrices(quat_xyzw: FloatArray) -> FloatArray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) in (x, y, z, w) order (normalised
    first: a tracker's quaternion is unit only to its float precision)."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def angle_axis(rotation: FloatArray) -> FloatArray:
    """The angle-axis vector (3,) of a rotation matrix: its unit axis times its angle in [0, pi] [rad].

    From the matrix's quaternion (the largest of its four candidates, Shepperd's method), so it is
    exact near 0 and near pi alike: angle ``2 atan2(|v|, w)`` with ``w >= 0``.
    """
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    candidates = (trace, m[0, 0], m[1, 1], m[2, 2])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    else:
        i, j, n = k - 1, k % 3, (k + 1) % 3
        s = 2.0 * np.sqrt(max(1.0 + m[i, i] - m[j, j] - m[n, n], 0.0))
        q = np.empty(4)
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[n] = (m[n, i] + m[i, n]) / s
        q[3] = (m[n, j] - m[j, n]) / s
    if q[3] < 0.0:
        q = -q
    vector_norm = float(np.linalg.norm(q[:3]))
    if vector_norm < 1e-15:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(vector_norm, q[3])
    return np.asarray(q[:3] / vector_norm * angle, dtype=np.float64)


def total_body_displacement(
    position0_in_world: FloatArray,
    quat0_xyzw: FloatArray,
    positionf_in_world: FloatArray,
    quatf_xyzw: FloatArray,
) -> FloatArray:
    """TBD (6,): ``|x|, |y|, |z|`` [m] and ``|alpha|, |beta|, |gamma|`` [rad] of the marker's
    displacement from t0 to tf, expressed in E_H(t0); NaN where a pose is missing."""
    r0 = rotation_matrices(quat0_xyzw)
    rf = rotation_matrices(quatf_xyzw)
    translation = r0.T @ (np.asarray(positionf_in_world) - np.asarray(position0_in_world))
    relative = r0.T @ rf
    if not np.all(np.isfinite(relative)):
        return np.full(6, np.nan)
    return np.asarray(np.abs(np.concatenate([translation, angle_axis(relative)])), dtype=np.float64)


def kept_axes(
    total_displacement_m: FloatArray, minimum_m: float = MIN_AXIS_DISPLACEMENT_M
) -> NDArray[np.bool_]:
    """Which axes (3,) of ``delta(tf)`` [m] the 2 cm rule keeps: those that moved at least ``minimum_m``."""
    return np.abs(np.asarray(total_displacement_m)) >= minimum_m


def control_distribution(
    quat0_xyzw: FloatArray, link_in_body: FloatArray, desired_in_world: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``b(t)`` and ``j(t)``, each (n, 3), and ``delta(tf)`` (3,) [m] of one dual-mode target.

    Args:
        quat0_xyzw: the body's orientation in W at t0, (4,).
        link_in_body: x_{H->E*} at the n instants from t0 to tf, (n, 3) [m].
        desired_in_world: x_{W->E*} at the same instants, (n, 3) [m].

    The axes the 2 cm rule leaves out are NaN in ``b`` and ``j`` (``delta(tf)`` keeps every axis).
    """
    link = np.asarray(link_in_body, dtype=np.float64)
    return _shares(quat0_xyzw, link - link[0], desired_in_world)


def mixed_control_distribution(
    quat0_xyzw: FloatArray, joystick_travel_in_world: FloatArray, desired_in_world: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``b(t)``, ``j(t)`` (n, 3) and ``delta(tf)`` (3,) [m] of one mixed-mode target, from the
    joystick's travel since t0 in W, (n, 3) [m] (see the module's docstring); axes left out as in
    :func:`control_distribution`."""
    r0 = rotation_matrices(quat0_xyzw)
    travel_in_start = np.asarray(joystick_travel_in_world, dtype=np.float64) @ r0  # rows: R0^T j(t)
    return _shares(quat0_xyzw, travel_in_start, desired_in_world)


def _shares(
    quat0_xyzw: FloatArray, delta_joystick: FloatArray, desired_in_world: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The body's and the joystick's shares of the desired point's displacement, given delta_J."""
    desired = np.asarray(desired_in_world, dtype=np.float64)
    r0 = rotation_matrices(quat0_xyzw)
    delta = (desired - desired[0]) @ r0  # each row is R0^T (x(t) - x(t0))
    delta_body = delta - delta_joystick
    total = delta[-1]
    kept = kept_axes(total)
    scale = np.where(kept, 1.0 / np.where(kept, total, 1.0), np.nan)
    return delta_body * scale, delta_joystick * scale, total


def normalised_time(t_s: FloatArray, t0_s: float, tf_s: float) -> FloatArray:
    """``(t - t0) / (tf - t0)`` in [0, 1] (all zero for a target validated at its appearance)."""
    span = tf_s - t0_s
    t = np.asarray(t_s, dtype=np.float64)
    return np.zeros_like(t) if span <= 0.0 else (t - t0_s) / span
