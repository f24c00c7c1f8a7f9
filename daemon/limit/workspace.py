"""Workspace box and keep-out boxes in the world frame W (``daemon.control.allowed_space``): removing the part
of a joint-velocity command that would carry the effector out of the workspace or into a keep-out box.

Both boxes are convex, which is what makes the velocity rule sound: for a point outside a convex box the
distance to it is a convex function, so a straight motion whose velocity has no component toward the
nearest point of the box (``v . n <= 0``) never gets closer to it. The rule is applied only inside a braking
band around each boundary, so motion along a boundary or away from it stays allowed everywhere.

Pure functions: the effector position, the Jacobian and the commands are inputs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.arrays import FloatArray
from common.reasons import LimitReason, keep_out_face, workspace_face
from common.rotations import Vec3
from daemon.control.allowed_space import FACE_NAMES, Box
from daemon.limit.joint_stages import max_abs

BoolArray = NDArray[np.bool_]


# Fixed clearance added to every braking band [m]: room for one tick of model error at rest.
CLEARANCE_M = 0.005
# Damping of the pseudo-inverse that maps a task-space correction back to the joints (twist units).
# Small, because the correction is verified and repeated: each pass leaves a fraction
# damping^2 / (sigma^2 + damping^2) of it undone.
CORRECTION_DAMPING = 1e-3
# A residual velocity this small along a forbidden direction counts as none [m/s] (1 um per second).
RESIDUAL_TOLERANCE_M_S = 1e-6
# Passes with the full 6-row Jacobian (the correction keeps the angular velocity), then with the 3 linear
# rows only (needed when locked joints leave fewer than 6 free ones), before the command is halted.
FULL_PASSES = 2
LINEAR_PASSES = 2


class Boundary(NamedTuple):
    """One boundary near the effector, as a half-space rule on its linear velocity.

    Attributes:
        forbidden_direction: unit vector in W; the rule is ``v . forbidden_direction <= 0``.
        distance_m: how far the effector is from crossing it [m]; <= 0 when already across.
        label: the status reason, ``workspace:<face>`` or ``keep_out:<k>:<face>``.
    """

    forbidden_direction: tuple[float, float, float]
    distance_m: float
    label: str


class BoundaryResult(NamedTuple):
    """Attributes:
    joint_velocities_rad_s: the corrected target [rad/s].
    reasons: the boundaries that acted, then ``boundary_halt`` when the correction failed and the
        target was set to zero.
    """

    joint_velocities_rad_s: FloatArray
    reasons: tuple[str, ...]


def _unit(axis: int, sign: float) -> tuple[float, float, float]:
    direction = [0.0, 0.0, 0.0]
    direction[axis] = sign
    return (direction[0], direction[1], direction[2])


def boundaries_near(position_in_world: Vec3, workspace: Box, keep_out: tuple[Box, ...]) -> list[Boundary]:
    """Every boundary rule of the workspace box and the keep-out boxes at this effector position.

    The workspace gives one rule per face (never leave through it). A keep-out box the effector is outside
    of gives one rule toward its nearest point (never get closer); one the effector is inside of (or on)
    gives one rule along its nearest face (never go deeper). Keep-out boxes are numbered from 0, in the
    order of ``safety.keep_out_boxes_in_world``.
    """
    return boundaries_within([float(x) for x in position_in_world], workspace, keep_out, math.inf)


def boundaries_within(
    position_in_world: list[float], workspace: Box, keep_out: tuple[Box, ...], widest_band_m: float
) -> list[Boundary]:
    """The rules of :func:`boundaries_near` no further than ``widest_band_m`` [m], in the same order.

    A rule further away cannot act this tick; its direction and label are not even built.
    """
    p = position_in_world
    rules: list[Boundary] = []
    low = workspace.min_m.tolist()
    high = workspace.max_m.tolist()
    for axis in range(3):
        distance = p[axis] - low[axis]
        if distance <= widest_band_m:
            rules.append(Boundary(_unit(axis, -1.0), distance, workspace_face(FACE_NAMES[2 * axis])))
        distance = high[axis] - p[axis]
        if distance <= widest_band_m:
            rules.append(Boundary(_unit(axis, 1.0), distance, workspace_face(FACE_NAMES[2 * axis + 1])))
    for index, box in enumerate(keep_out):
        low = box.min_m.tolist()
        high = box.max_m.tolist()
        # From the effector to the nearest point of the box (zero when inside or on it).
        gap = [min(max(p[a], low[a]), high[a]) - p[a] for a in range(3)]
        distance = math.sqrt(gap[0] ** 2 + gap[1] ** 2 + gap[2] ** 2)
        if distance > 0.0:
            if not distance <= widest_band_m:
                continue
            axis = max(range(3), key=lambda a: abs(gap[a]))
            face = FACE_NAMES[2 * axis + (0 if gap[axis] > 0.0 else 1)]
            direction = (gap[0] / distance, gap[1] / distance, gap[2] / distance)
            rules.append(Boundary(direction, distance, keep_out_face(index, face)))
        else:
            depths = [
                p[a] - low[a] if f % 2 == 0 else high[a] - p[a] for f, a in enumerate((0, 0, 1, 1, 2, 2))
            ]
            face_index = min(range(6), key=lambda f: depths[f])
            if not -depths[face_index] <= widest_band_m:
                continue
            axis = face_index // 2
            # Deeper is away from the nearest face: +axis from a min face, -axis from a max face.
            deeper = _unit(axis, 1.0 if face_index % 2 == 0 else -1.0)
            rules.append(Boundary(deeper, -depths[face_index], keep_out_face(index, FACE_NAMES[face_index])))
    return rules


def _dot(a: tuple[float, float, float], b: list[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _project(velocity: list[float], rules: list[Boundary]) -> list[float]:
    """Cyclic projection of ``velocity`` onto every half-space ``v . n <= 0`` [m/s].

    Orthogonal faces (a workspace corner) need one sweep; a keep-out gradient beside a workspace face a few.
    """
    v = list(velocity)
    for _ in range(10):
        moved = False
        for rule in rules:
            along = _dot(rule.forbidden_direction, v)
            if along > 0.0:
                n = rule.forbidden_direction
                v = [v[0] - along * n[0], v[1] - along * n[1], v[2] - along * n[2]]
                moved = True
        if not moved:
            break
    return v


def braking_time_s(previous_rad_s: FloatArray, target_rad_s: FloatArray, acceleration_rad_s2: float) -> float:
    """How long the rate limiter takes to go from ``previous`` to a command no larger than ``target`` [s].

    The limiter moves every joint by at most ``acceleration * dt`` per tick, so going from ``previous`` to
    any command whose joints are no larger than ``target``'s takes at most
    ``(max|previous| + max|target|) / acceleration``.
    """
    largest_previous = max_abs(np.asarray(previous_rad_s, dtype=np.float64).tolist())
    largest_target = max_abs(np.asarray(target_rad_s, dtype=np.float64).tolist())
    return (largest_previous + largest_target) / acceleration_rad_s2


def active_boundaries(
    rules: list[Boundary],
    previous_velocity_m_s: list[float],
    target_velocity_m_s: list[float],
    braking_time: float,
    reaction_time_s: float,
) -> list[Boundary]:
    """The rules the target breaks inside their braking band.

    The band is ``CLEARANCE_M + speed * (braking_time / 2 + reaction_time)``, with ``speed`` the current
    command's speed toward the boundary: once the target has none, the ramp takes that speed linearly to
    zero (covering half of ``speed * braking_time``), after one tick of reaction. The check runs every
    tick, so a target accepted now is braked in time later: within one tick the speed grows by one
    acceleration step only, which the clearance covers.

    This is an estimate, not a bound: the Jacobian turns as the arm moves, and a target that changes
    every tick can stretch the ramp (up to twice the distance, for a geometric instead of a linear
    decay). The desired point is clamped upstream and the robot's own protection zones stay the
    independent layer; the tests measure the approach to a wall and a keep-out box at full speed.
    """
    active = []
    for rule in rules:
        if _dot(rule.forbidden_direction, target_velocity_m_s) <= RESIDUAL_TOLERANCE_M_S:
            continue
        speed = max(_dot(rule.forbidden_direction, previous_velocity_m_s), 0.0)
        band = CLEARANCE_M + speed * (0.5 * braking_time + reaction_time_s)
        if rule.distance_m <= band:
            active.append(rule)
    return active


def damped_pseudo_inverse(jacobian: FloatArray, free_joints: FloatArray) -> FloatArray:
    """``J_f^T (J_f J_f^T + damping^2 I)^-1`` over the free joints only, shape (n, rows).

    ``free_joints`` is 1.0 for a joint the correction may use and 0.0 for a locked one (its column is
    removed, so the correction never moves it).
    """
    free_jacobian = jacobian * free_joints
    rows = free_jacobian.shape[0]
    gram = free_jacobian @ free_jacobian.T + (CORRECTION_DAMPING**2) * np.eye(rows)
    # gram is symmetric: solve(gram, J_f)^T = J_f^T gram^-1.
    return np.asarray(np.linalg.solve(gram, free_jacobian).T, dtype=np.float64)


def limit_boundaries(
    target_rad_s: FloatArray,
    previous_rad_s: FloatArray,
    jacobian: FloatArray,
    position_in_world: Vec3,
    workspace: Box,
    keep_out: tuple[Box, ...],
    locked_joints: BoolArray,
    ramp_acceleration_rad_s2: float,
    reaction_time_s: float,
) -> BoundaryResult:
    """Remove from ``target`` the effector velocity that breaks a boundary inside its braking band.

    The removal is computed in task space (projection of the linear velocity onto the allowed half-spaces),
    mapped back by a damped pseudo-inverse of the Jacobian over the joints not in ``locked_joints`` (the
    joint-limit stage froze them), then verified on the recomputed velocity and repeated. If a few passes
    cannot do it (a singular Jacobian, too few free joints), the target becomes zero (``boundary_halt``).

    Args:
        target_rad_s: the command so far [rad/s], shape (n,).
        previous_rad_s: the command being executed [rad/s], for the braking band.
        jacobian: 6 x n, linear rows first, in W.
        position_in_world: effector position in W [m].
        workspace / keep_out: the boxes in W.
        locked_joints: True for joints the correction may not use, shape (n,).
        ramp_acceleration_rad_s2: the rate limiter's acceleration this tick [rad/s^2].
        reaction_time_s: one tick, the delay before a new command acts [s].
    """
    target, reasons = boundary_stage(
        np.asarray(target_rad_s, dtype=np.float64).tolist(),
        np.asarray(previous_rad_s, dtype=np.float64),
        jacobian,
        [float(x) for x in position_in_world],
        workspace,
        keep_out,
        np.asarray(locked_joints, dtype=bool).tolist(),
        ramp_acceleration_rad_s2,
        reaction_time_s,
    )
    return BoundaryResult(np.array(target, dtype=np.float64), reasons)


def boundary_stage(
    target_rad_s: list[float],
    previous_rad_s: FloatArray,
    jacobian: FloatArray,
    position_in_world: list[float],
    workspace: Box,
    keep_out: tuple[Box, ...],
    locked_joints: list[bool],
    ramp_acceleration_rad_s2: float,
    reaction_time_s: float,
) -> tuple[list[float], tuple[str, ...]]:
    """:func:`limit_boundaries` with the target, position and locked joints as lists (the previous
    command stays an array: it only enters a matrix product)."""
    linear = jacobian[:3]
    previous_velocity = (linear @ previous_rad_s).tolist()
    braking = (max_abs(previous_rad_s.tolist()) + max_abs(target_rad_s)) / ramp_acceleration_rad_s2
    # No band is wider than this: rules further away cannot act, and usually none is this close.
    widest_band = CLEARANCE_M + math.hypot(*previous_velocity) * (0.5 * braking + reaction_time_s)
    rules = boundaries_within(position_in_world, workspace, keep_out, widest_band)
    if not rules:
        return target_rad_s, ()
    free = np.array([0.0 if locked else 1.0 for locked in locked_joints], dtype=np.float64)
    inverses: dict[int, FloatArray] = {}
    target = np.array(target_rad_s, dtype=np.float64)
    labels: dict[str, None] = {}
    for attempt in range(FULL_PASSES + LINEAR_PASSES + 1):
        velocity = (linear @ target).tolist()
        active = active_boundaries(rules, previous_velocity, velocity, braking, reaction_time_s)
        if not active:
            return target.tolist(), tuple(labels)
        labels.update(dict.fromkeys(rule.label for rule in active))
        if attempt == FULL_PASSES + LINEAR_PASSES:
            break
        allowed = _project(velocity, active)
        task_delta = [a - v for a, v in zip(allowed, velocity, strict=True)]
        # The full Jacobian holds the angular velocity; the linear rows alone leave more freedom.
        rows = 6 if attempt < FULL_PASSES else 3
        if rows not in inverses:
            inverses[rows] = damped_pseudo_inverse(jacobian[:rows], free)
        target = target + inverses[rows] @ np.array(task_delta + [0.0] * (rows - 3))
    return [0.0] * len(target_rad_s), (*labels, LimitReason.BOUNDARY_HALT)
