"""The control law for the desired effector point, as pure functions: the paper's three modes, and
per-axis mixing and the bubble, and the amplification of the body's motion that fits them to a small
range of motion.

Notation (paper, Section "Teleoperation control modes"): W the world frame, E_H the body frame (thorax
or head marker), E* the desired effector frame. ``rotation_body_in_world`` is R_{W -> E_H}(t) (maps body
coordinates to W), ``position_body_in_world`` is x_{W -> E_H}(t), ``link_in_body`` is x_{E_H -> E*}(t).
The integrals of Eqs. 3 and 6 are integrated one control step at a time (explicit Euler, exact for a
velocity held constant over the step, which is what a zero-order-hold joystick sample is).

Every input is explicit, ``dt_s`` included; nothing here reads a clock.
"""

from __future__ import annotations

import numpy as np

from common.rotations import Mat3, Vec3, axis_angle_to_matrix, matrix_to_axis_angle


def shape_link(rotation_body_in_world: Mat3, position_body_in_world: Vec3, point_in_world: Vec3) -> Vec3:
    """The link vector that puts the tip on ``point_in_world`` for this body pose.

    At t0 the paper shapes the link from the effector position (Eq. 4 solved for x_{E_H -> E}(t0)):
    ``x_H->E(t0) = R_W->H(t0)^T (x_W->E(t0) - x_W->H(t0))``. Re-anchoring uses the same function with the
    current desired point, so the desired position does not jump.

    Returns:
        The link in the body frame [m].
    """
    return np.asarray(rotation_body_in_world.T @ (point_in_world - position_body_in_world), dtype=np.float64)


def body_tip_position(rotation_body_in_world: Mat3, position_body_in_world: Vec3, link_in_body: Vec3) -> Vec3:
    """Eqs. 4 and 5: ``x*(t) = R_W->H(t) x_H->E*(t) + x_W->H(t)`` [m]."""
    return np.asarray(rotation_body_in_world @ link_in_body + position_body_in_world, dtype=np.float64)


def joystick_step(desired_position_in_world: Vec3, joystick_velocity_in_world: Vec3, dt_s: float) -> Vec3:
    """Eq. 3, one step: ``x*(t + dt) = x*(t) + v_J dt`` [m], velocity in W [m/s]."""
    return np.asarray(desired_position_in_world + joystick_velocity_in_world * dt_s, dtype=np.float64)


def dual_link_step(
    link_in_body: Vec3, rotation_body_in_world: Mat3, joystick_velocity_in_world: Vec3, dt_s: float
) -> Vec3:
    """Eq. 6, one step: the link grows by the joystick velocity rotated into the body frame.

    ``x_H->E*(t + dt) = x_H->E*(t) + R_H->W(t) v_J dt`` with ``R_H->W = R_W->H^T``.

    Returns:
        The new link in the body frame [m].
    """
    return np.asarray(
        link_in_body + rotation_body_in_world.T @ joystick_velocity_in_world * dt_s, dtype=np.float64
    )


def mixed_point(
    start_point_in_world: Vec3,
    rotation_start_body_in_world: Mat3,
    body_tip_in_world: Vec3,
    joystick_travel_in_world: Vec3,
    from_body: tuple[bool, bool, bool],
) -> Vec3:
    """Per-axis mixing: each axis of the body frame at t0 takes its motion from one input.

    ``x*(t) = x*(t0) + R0 (M (R0^T (x_B(t) - x*(t0))) + (I - M) (R0^T j(t)))`` with R0 = R_W->H(t0),
    x_B(t) the body-mode tip (Eqs. 4-5, the link shaped at t0), j(t) the joystick's travel in W since
    t0 (Eq. 3's integral) and M the diagonal of ``from_body``. All axes on the body is body mode, all on
    the joystick is joystick mode (each to rounding); with a still body the joystick's axes move as in
    dual mode.

    Args:
        start_point_in_world: x*(t0) [m].
        rotation_start_body_in_world: R_W->H(t0), the body frame's axes at t0 in W.
        body_tip_in_world: x_B(t) [m].
        joystick_travel_in_world: j(t) [m].
        from_body: per axis of the body frame at t0 (X, Y, Z), True when the body moves the point on it.

    Returns:
        x*(t) [m].
    """
    body_in_start = rotation_start_body_in_world.T @ (body_tip_in_world - start_point_in_world)
    joystick_in_start = rotation_start_body_in_world.T @ joystick_travel_in_world
    mixed = np.where(from_body, body_in_start, joystick_in_start)
    return np.asarray(start_point_in_world + rotation_start_body_in_world @ mixed, dtype=np.float64)


def on_joystick_axes(
    rotation_start_body_in_world: Mat3, vector_in_world: Vec3, from_body: tuple[bool, bool, bool]
) -> Vec3:
    """Per-axis mixing: the part of a vector in W (a velocity, a displacement, a direction) that lies on
    the joystick's axes of the body frame at t0, in W: ``R0 (I - M) R0^T v``, the projector of
    :func:`mixed_point`'s joystick term."""
    in_start = rotation_start_body_in_world.T @ vector_in_world
    return np.asarray(rotation_start_body_in_world @ np.where(from_body, 0.0, in_start), dtype=np.float64)


def bubble_rotation(
    rotation_start_body_in_world: Mat3, rotation_body_in_world: Mat3, zone_rad: float
) -> tuple[Mat3, float]:
    """Bubble mode: the body's rotation held to the neutral zone around its rotation at t0.

    With phi = log(R0^T R(t)) (the body's turn since t0, in its frame at t0) and |phi| its angle: inside
    the zone (|phi| <= zone) R(t) itself, exactly; past it ``R_c = R0 Exp(phi zone / |phi|)``, the posture
    on the zone's border in the same direction.

    Returns:
        R_c, and the body's turn since t0, |phi| [rad].
    """
    turn = matrix_to_axis_angle(rotation_start_body_in_world.T @ rotation_body_in_world)
    angle = float(np.linalg.norm(turn))
    if angle <= zone_rad:
        return rotation_body_in_world, angle
    return rotation_start_body_in_world @ axis_angle_to_matrix(turn * (zone_rad / angle)), angle


def bubble_position(
    position_start_body_in_world: Vec3, position_body_in_world: Vec3, zone_m: float
) -> tuple[Vec3, float]:
    """Bubble mode: the body's position held to the neutral zone (a ball of ``zone_m`` [m]) around its
    position at t0: ``p(t)`` itself, exactly, inside; past it the point of the ball's surface toward it.

    Returns:
        p_c [m], and the body's displacement since t0 [m].
    """
    offset = position_body_in_world - position_start_body_in_world
    distance = float(np.linalg.norm(offset))
    if distance <= zone_m:
        return position_body_in_world, distance
    return np.asarray(position_start_body_in_world + offset * (zone_m / distance), dtype=np.float64), distance


def bubble_link_step(
    link_in_body: Vec3,
    rotation_body_in_world: Mat3,
    position_body_in_world: Vec3,
    rotation_held_in_world: Mat3,
    position_held_in_world: Vec3,
    rate_per_s: float,
    dt_s: float,
) -> Vec3:
    """Bubble mode, one step past the zone: the excess posture drives the link's tip at a rate.

    The tip the body would put with the link rigid, ``x_B = R l + p``, leads the held one,
    ``x_c = R_c l + p_c``; that lead times the rate gain is the tip's velocity ``v_B = k (x_B - x_c)``
    [m/s], which grows the link as dual mode's joystick does (Eq. 6): ``l(t + dt) = l(t) + R_c^T v_B dt``.
    It is zero on the zone's border, so the motion starts smoothly.

    Returns:
        The new link in the body frame [m].
    """
    lead = (rotation_body_in_world - rotation_held_in_world) @ link_in_body + (
        position_body_in_world - position_held_in_world
    )
    return np.asarray(link_in_body + rotation_held_in_world.T @ (rate_per_s * lead) * dt_s, dtype=np.float64)


def amplify_rotation(rotation_start_body_in_world: Mat3, rotation_body_in_world: Mat3, gain: float) -> Mat3:
    """The body's rotation since t0 scaled by ``gain``, applied in the body frame at t0.

    ``R_a = R0 Exp(k log(R0^T R(t)))``: the same axis as the body's turn since t0, ``k`` times its angle.
    With ``k = 1`` it is R(t) to rounding (:func:`amplified_body_pose` then takes R(t) itself). The
    amplified angle ``k |phi|`` wraps past pi: a gain is for a small range of motion, where it stays far
    below.
    """
    turn = matrix_to_axis_angle(rotation_start_body_in_world.T @ rotation_body_in_world)
    return np.asarray(rotation_start_body_in_world @ axis_angle_to_matrix(turn * gain), dtype=np.float64)


def amplified_body_pose(
    rotation_start_body_in_world: Mat3,
    position_start_body_in_world: Vec3,
    rotation_body_in_world: Mat3,
    position_body_in_world: Vec3,
    rotation_gain: float,
    translation_gain: float,
    pivot_in_body: Vec3 | None = None,
) -> tuple[Mat3, Vec3]:
    """The pose the link is carried by when the body's motion since t0 is amplified
    (``control.amplification``, fitted to the user's range of motion).

    ``R_a = R0 Exp(k_r log(R0^T R(t)))``; the body's pivot ``c`` (the point it turns about, in its
    frame: a thorax's lower back, a head's neck; 0: the body frame's origin) at ``q = p + R c`` moves
    ``k_t`` times as far as it did since t0, ``q_a = q0 + k_t (q - q0)``, and the link swings about it:
    ``p_a = q_a - R_a c``, so the tip is ``q_a + R_a (l - c)``. The translation that comes with a turn
    about the pivot is then part of the turn, not amplified as a lean. The paper's equations (Eqs.
    4-6, the bubble's) run on (R_a, p_a) as on the body's own pose. At t0 it is the body's pose (to
    rounding with a pivot, exactly without), so attaching the link never jumps. Gains of 1 take the
    body's pose itself: the paper's body mode, bit for bit.

    Returns:
        R_a (maps body coordinates to W), p_a [m].
    """
    if rotation_gain == 1.0 and translation_gain == 1.0:
        return rotation_body_in_world, position_body_in_world
    rotation = (
        rotation_body_in_world
        if rotation_gain == 1.0
        else amplify_rotation(rotation_start_body_in_world, rotation_body_in_world, rotation_gain)
    )
    if pivot_in_body is None or not pivot_in_body.any():
        moved = position_body_in_world - position_start_body_in_world
        return rotation, np.asarray(position_start_body_in_world + translation_gain * moved, dtype=np.float64)
    pivot_start = position_start_body_in_world + rotation_start_body_in_world @ pivot_in_body
    pivot_moved = position_body_in_world + rotation_body_in_world @ pivot_in_body - pivot_start
    position = pivot_start + translation_gain * pivot_moved - rotation @ pivot_in_body
    return rotation, np.asarray(position, dtype=np.float64)
