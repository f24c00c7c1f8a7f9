"""QP servo: the resolved-rate twist tracked by joint velocities under joint limits and keep-out boxes.

The alternative to :func:`daemon.control.resolved_rate.resolved_rate` (``control.solver: qp``). The
variable is the joint velocity qdot [rad/s]; each tick solves

    min  ||J qdot - v||^2 + lambda^2 ||qdot||^2 + w ||qdot - qdot_posture||^2
    s.t. lo <= qdot <= hi                                 (speed caps, joint limits, acceleration)
         n . (J_p qdot) >= -gamma d / dt                  (each arm point near a keep-out box)

with ``v`` the resolved-rate twist ``k [x* - x; log(R* R^T)]`` (orientation held), first scaled as the
damped pseudo-inverse would scale it under the speed caps (so that, with no constraint active, the QP
gives the pseudo-inverse's answer), and ``qdot_posture = k (q_start - q)``, a small pull toward the
model's start posture that uses the Gen3's redundancy. The bounds ``lo``/``hi``:

- the joint speed caps;
- joint position limits as a velocity damper that vanishes at the margin: ``(upper_band - q) / T``
  with ``T`` the time the acceleration limit needs to stop a joint at its speed cap; never below zero
  (a joint inside its margin may leave it, it is not pushed out: resolved_rate's freeze rule);
- the acceleration limit around the previous command (``+- a_max dt``), which yields to the two above,
  and to the boxes when the previous command already breaks a box row (then the output limiter's
  acceleration stage shapes the change).

A keep-out row, for each (arm point, box) pair whose point is within ``activation_distance_m`` of the
box grown by the point's radius: the face the point is outside of with the largest separation ``d``
[m], normal ``n``; the point may slide along the face and approach it by at most ``gamma`` of the gap
per tick, never cross it (a discrete velocity damper). Boxes are fixed in W
(``safety.keep_out_boxes_in_world``) or attached to the tracked body (``control.qp.body_boxes``, in
E_H, placed at each tick's body pose, their own motion added to the row: :mod:`keep_out_rows`). With
body boxes and no body pose this tick, the last one seen since the arm places them; with none seen,
the step is :class:`Failed` (``body_box_unplaced``): the arm does not move near a person it cannot place.

Most ticks need no solver. When the objective's free minimiser meets every bound and row, it is the
solution; when it does not, a few steps of an active-set method from the last tick's active set
(:mod:`active_set`) give the exact solution whenever the KKT conditions certify it. Only what those
leave is ProxQP's (dense, box constraints), warm-started from its previous solve, with an iteration cap
on both its loops and a time cap checked after the solve (ProxQP has no clock of its own); the result
is :class:`Solved` or :class:`Failed` with a reason word, never an exception.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from proxsuite import proxqp  # type: ignore[import-untyped]

from common.arrays import FloatArray, IntArray
from common.linalg import solve_vector
from common.reasons import LimitReason
from common.rotations import Mat3, RigidPose, Vec3
from daemon.config.models import DEFAULT_ARM_POINTS, Config
from daemon.control.active_set import PRIMAL_TOLERANCE, solve_active_set, violations
from daemon.control.allowed_space import Box
from daemon.control.keep_out_rows import INFINITY, KeepOutRows
from daemon.control.keep_out_view import KeepOutView, place_keep_out, placed_fixed_boxes
from daemon.control.resolved_rate import ServoLimits, damped_least_squares, limit_scale, pose_error_twist
from daemon.control.robot_model import RobotModel

_ACTIVE_TOLERANCE = 1e-7  # a bound or row met within this is reported active [rad/s, m/s]
_INFEASIBLE_RESIDUAL = 1e-6  # a capped solve still this far outside its constraints is infeasible
_FEASIBLE_RESIDUAL = 1e-9  # ... and one this close to them, with a dual residual under
_NEAR_OPTIMAL = 1e-6  # this, is used as solved


@dataclass(frozen=True)
class ArmPoint:
    """A link frame's origin kept out of the boxes, with a sphere of ``radius_m`` [m] around it."""

    frame: str
    frame_id: int
    radius_m: float


@dataclass(frozen=True)
class QpSettings:
    """Attributes (units in the names): see ``control.qp`` in :mod:`daemon.config.models`."""

    gain_per_s: float
    damping: float
    posture_weight: float
    joint_acceleration_rad_s2: float
    activation_distance_m: float
    gamma: float
    max_iterations: int
    time_limit_s: float
    nominal_dt_s: float


class _Bounds(NamedTuple):
    """A solve's bounds and rows, kept with its solution to name the active ones."""

    low: FloatArray
    high: FloatArray
    safe_low: FloatArray
    safe_high: FloatArray
    cap: FloatArray
    rows: FloatArray
    row_low: FloatArray
    row_faces: IntArray
    keep_out: KeepOutRows


@dataclass(frozen=True)
class Solved:
    """Attributes:
    joint_velocities_rad_s: the command [rad/s].
    iterations: ProxQP's iterations (0: no ProxQP solve).
    scale: the factor the twist was scaled by under the speed caps, in (0, 1].
    bounds: what :attr:`active` is judged against (the solve's bounds and rows); None: nothing bound.
    solved_by: ``free`` (the free minimiser met every constraint), ``active_set`` (the certified
        shortcut of :mod:`active_set`) or ``proxqp``.
    """

    joint_velocities_rad_s: FloatArray
    iterations: int
    scale: float
    bounds: _Bounds | None = None
    solved_by: str = "free"

    @property
    def active(self) -> tuple[str, ...]:
        """The constraints met at the solution (``joint_speed:<j>``, ``joint_limit:<j>``,
        ``acceleration:<j>`` with joints from 1, ``keep_out:<box>:<frame>:<face>``,
        ``body_box:<box>:<frame>:<face>`` with boxes from 0 in their config list): worked out when
        asked (tests, benchmarks), not every tick."""
        if self.bounds is None:
            return ()
        return _active(self.joint_velocities_rad_s, self.bounds)


class Failed(NamedTuple):
    """Attributes: reason: ``qp_infeasible``, ``qp_max_iterations``, ``qp_time_limit``, ``qp_failed`` or
    ``body_box_unplaced``."""

    reason: LimitReason


def arm_points_of(config: Config, model: RobotModel) -> tuple[ArmPoint, ...]:
    """The configured arm points (the model's own if ``control.qp.arm_points`` is null).

    Raises:
        ValueError: naming the key, the frame and the frames the model has, for a frame not in it.
    """
    points = config.control.qp.arm_points
    key = "control.qp.arm_points"
    if points is None:
        points, key = DEFAULT_ARM_POINTS[model.name], f"the default {key} of {model.name}"
    allowed = model.frame_names
    found = []
    for index, point in enumerate(points):
        if point.frame not in allowed:
            raise ValueError(
                f"{key}[{index}].frame = {point.frame!r}: not a link frame of {model.name}; "
                f"allowed: {', '.join(allowed)}"
            )
        found.append(ArmPoint(point.frame, model.frame_id(point.frame), point.radius_m))
    return tuple(found)


class QpServo:
    """The QP servo of one arm, with the solver it keeps between ticks for warm starts.

    Args:
        model: the arm's kinematics (the arm points' positions and Jacobians in W).
        limits: the servo's caps and joint limits (the same as the pseudo-inverse's).
        keep_out: the boxes fixed in W the arm points stay out of.
        arm_points: the points and their radii.
        settings: gains, weights and the solver's caps.
        body_boxes: the boxes in the tracked body's frame E_H (moving with it) the arm points stay out of.
    """

    def __init__(
        self,
        model: RobotModel,
        limits: ServoLimits,
        keep_out: tuple[Box, ...],
        arm_points: tuple[ArmPoint, ...],
        settings: QpSettings,
        body_boxes: tuple[Box, ...] = (),
    ) -> None:
        self._model = model
        self._limits = limits
        self._settings = settings
        self._arm_points = arm_points
        self._frame_ids = tuple(point.frame_id for point in arm_points)
        self._fixed_boxes_shown, self._body_boxes = placed_fixed_boxes(keep_out), body_boxes
        n = model.joint_count
        self._n = n
        self._keep_out = KeepOutRows(
            tuple(point.frame for point in arm_points),
            [point.radius_m for point in arm_points],
            keep_out,
            body_boxes,
            settings.activation_distance_m,
            settings.gamma,
        )
        # The body pose that places the body boxes (the newest seen since the arm), how long ago it came
        # [s], and the boxes' own motion: the distinct pose before it and the time between the two
        # (a source slower than the loop repeats a pose between its samples: the motion is held, not
        # zero on the repeats and a burst on the next sample).
        self._body_pose_in_world: RigidPose | None = None
        self._since_body_pose_s = 0.0
        self._body_motion: tuple[RigidPose, float] | None = None
        self._start_rad = model.start_joint_positions_rad
        self._continuous = model.continuous_joints
        self._has_continuous = bool(self._continuous.any())  # once: the model does not change
        # Time to stop a joint from its speed cap at the acceleration limit: the joint limit damper's
        # horizon, so that approaching a margin never needs more than the acceleration limit.
        self._limit_horizon_s = float(np.max(limits.joint_speed_rad_s)) / settings.joint_acceleration_rad_s2
        self._damped_identity = (settings.damping**2 + settings.posture_weight) * np.eye(n)
        self._solver = self._new_solver()
        self._initialised = False
        # The constraints met at the last tick's solution (active_set's numbering): the next guess.
        self._active_guess: tuple[int, ...] = ()

    @classmethod
    def from_config(
        cls, config: Config, model: RobotModel, limits: ServoLimits, keep_out: tuple[Box, ...]
    ) -> QpServo:
        """The servo of ``config.control`` for ``model`` (raises ValueError for an unknown frame)."""
        control, qp = config.control, config.control.qp
        settings = QpSettings(
            gain_per_s=control.gain_per_s,
            damping=control.damping,
            posture_weight=qp.posture_weight,
            joint_acceleration_rad_s2=config.safety.joint_acceleration_limit_rad_s2,
            activation_distance_m=qp.activation_distance_m,
            gamma=qp.gamma,
            max_iterations=qp.max_iterations,
            time_limit_s=qp.time_limit_s,
            nominal_dt_s=1.0 / config.loop.rate_hz,
        )
        body_boxes = tuple(Box(np.array(box.min_m), np.array(box.max_m)) for box in qp.body_boxes)
        return cls(model, limits, keep_out, arm_points_of(config, model), settings, body_boxes)

    def keep_out_view(
        self, joint_positions_rad: FloatArray, body_pose_in_world: RigidPose | None
    ) -> KeepOutView:
        """The boxes and arm points as the state shows them; the body boxes at ``body_pose_in_world``,
        or where the servo last placed them (left out when it never did)."""
        body = body_pose_in_world if body_pose_in_world is not None else self._body_pose_in_world
        return place_keep_out(
            self._model,
            tuple(point.frame for point in self._arm_points),
            self._frame_ids,
            tuple(point.radius_m for point in self._arm_points),
            self._fixed_boxes_shown,
            self._body_boxes,
            joint_positions_rad,
            body,
        )

    def _new_solver(self) -> proxqp.dense.QP:
        solver = proxqp.dense.QP(self._n, 0, self._keep_out.count, True)
        s = solver.settings
        # Tight: the damping leaves eigenvalues of lambda^2 in H, so a dual error e moves qdot by
        # e / lambda^2; the duality gap check catches a multiplier left on a bound that is not met.
        s.eps_abs, s.eps_rel = 1e-11, 0.0
        s.check_duality_gap = True
        s.eps_duality_gap_abs, s.eps_duality_gap_rel = 1e-11, 0.0
        s.default_rho = 1e-8  # a small proximal term: the unconstrained answer to ~1e-10 in one step
        s.max_iter = self._settings.max_iterations
        s.max_iter_in = self._settings.max_iterations  # the inner loop too: an infeasible solve is bounded
        s.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        return solver

    def reset(self) -> None:
        """Forget the warm start and the body poses (at an arm: both belong to the motion before, and
        the person may have moved since)."""
        self._restart_solver()
        self._active_guess = ()
        self._body_pose_in_world = None
        self._since_body_pose_s = 0.0
        self._body_motion = None

    def _restart_solver(self) -> None:
        self._solver = self._new_solver()
        self._initialised = False

    def step(
        self,
        effector_pose_in_world: RigidPose,
        jacobian: FloatArray,
        desired_position_in_world: Vec3,
        desired_rotation_in_world: Mat3,
        joint_positions_rad: FloatArray,
        previous_command_rad_s: FloatArray,
        dt_s: float,
        body_pose_in_world: RigidPose | None = None,
    ) -> Solved | Failed:
        """One servo step at the joints ``joint_positions_rad`` [rad], the effector's 6 x n Jacobian in W,
        ``dt_s`` [s] after the previous command ``previous_command_rad_s`` [rad/s], the tracked body
        at ``body_pose_in_world`` (T_{W -> E_H}; None: not seen this tick)."""
        settings, limits = self._settings, self._limits
        dt = dt_s if dt_s > 0.0 else settings.nominal_dt_s
        if self._keep_out.has_body_boxes:
            self._see_body(body_pose_in_world, max(dt_s, 0.0))
            if self._body_pose_in_world is None:
                return Failed(LimitReason.BODY_BOX_UNPLACED)
        twist = pose_error_twist(
            effector_pose_in_world, desired_position_in_world, desired_rotation_in_world, settings.gain_per_s
        )
        # The twist the pseudo-inverse would end up asking for after its uniform scaling.
        scale = limit_scale(damped_least_squares(jacobian, twist, settings.damping), jacobian, limits)
        twist *= scale
        posture_error = self._start_rad - joint_positions_rad
        if self._has_continuous:
            wrapped = np.mod(posture_error + np.pi, 2.0 * np.pi) - np.pi
            posture_error = np.where(self._continuous, wrapped, posture_error)
        hessian = jacobian.T @ jacobian + self._damped_identity
        gradient = -(jacobian.T @ twist) - settings.posture_weight * settings.gain_per_s * posture_error

        cap = limits.joint_speed_rad_s
        horizon_s = self._limit_horizon_s
        safe_low = np.maximum(
            -cap, np.minimum((limits.lower_band_rad - joint_positions_rad) / horizon_s, 0.0)
        )
        safe_high = np.minimum(
            cap, np.maximum((limits.upper_band_rad - joint_positions_rad) / horizon_s, 0.0)
        )
        step = settings.joint_acceleration_rad_s2 * dt
        # The acceleration window clipped into the safe range: where they do not meet, the safe end
        # nearest to the window (the joint slows as fast as it may; the limiter shapes the rest).
        # (np.minimum(np.maximum(...)) is np.clip's own formula, without its overhead.)
        low = np.minimum(np.maximum(previous_command_rad_s - step, safe_low), safe_high)
        high = np.minimum(np.maximum(previous_command_rad_s + step, safe_low), safe_high)

        previous_body, between_s = self._body_motion if self._body_motion is not None else (None, 0.0)
        rows, row_low, row_faces = self._box_rows(joint_positions_rad, dt, previous_body, between_s)
        if rows.shape[0]:
            nearest = np.minimum(np.maximum(previous_command_rad_s, low), high)
            if (row_low - rows @ nearest).max() > _ACTIVE_TOLERANCE:
                # The previous command already breaks a box row: the window may leave no feasible
                # command, the safe range always does (0 is in it, and in every row of a point outside).
                low, high = safe_low, safe_high
        # The usual tick: no constraint binds. The objective is strictly convex, so when its free
        # minimiser H^-1 (-g) (one 7 x 7 solve) meets every bound and row it is the QP's solution
        # itself, and no solver is needed.
        free = solve_vector(hessian, -gradient)
        # By how much it breaks each bound and row (active_set's numbering; <= 0: it holds).
        broken = violations(free, low, high, rows, row_low)
        if not math.isfinite(float(broken.sum())):
            # A non-finite Jacobian, twist, joint position, command or body pose (each reaches the
            # free minimiser or a bound): nothing to trust.
            return Failed(LimitReason.QP_FAILED)
        if broken.max() <= 0.0:
            self._active_guess = ()
            return Solved(free, 0, scale)
        bounds = _Bounds(low, high, safe_low, safe_high, cap, rows, row_low, row_faces, self._keep_out)
        shortcut = solve_active_set(
            hessian, gradient, low, high, rows, row_low, self._active_guess, free, broken
        )
        if shortcut is not None:
            self._active_guess = shortcut.active
            return Solved(shortcut.x, 0, scale, bounds, "active_set")
        solved = self._solve(hessian, gradient, bounds, scale)
        if isinstance(solved, Solved):
            x = solved.joint_velocities_rad_s
            tight = violations(x, low, high, rows, row_low) > -PRIMAL_TOLERANCE
            self._active_guess = tuple(np.flatnonzero(tight).tolist())
        else:
            self._active_guess = ()
        return solved

    def _see_body(self, body_pose_in_world: RigidPose | None, dt_s: float) -> None:
        """Take this tick's body pose (None: not seen) ``dt_s`` [s] after the previous tick."""
        self._since_body_pose_s += dt_s
        newest = self._body_pose_in_world
        if body_pose_in_world is None or (
            newest is not None
            and body_pose_in_world.position.tobytes() == newest.position.tobytes()
            and body_pose_in_world.rotation.tobytes() == newest.rotation.tobytes()
        ):
            return  # nothing new: the boxes stay placed by the newest pose, their motion held
        if newest is not None and self._since_body_pose_s > 0.0:
            self._body_motion = (newest, self._since_body_pose_s)
        else:  # the first pose since the arm: the boxes are still
            self._body_motion = None
        self._body_pose_in_world = body_pose_in_world
        self._since_body_pose_s = 0.0

    def _box_rows(
        self,
        joint_positions_rad: FloatArray,
        dt_s: float,
        previous_body_pose_in_world: RigidPose | None,
        velocity_dt_s: float,
    ) -> tuple[FloatArray, FloatArray, IntArray]:
        """The keep-out rows ``n . J_p``, their lower bounds (free rows where far) and their faces."""
        if not self._keep_out.count:
            return np.zeros((0, self._n)), np.zeros(0), np.zeros(0, dtype=np.intp)
        positions, jacobians = self._model.frame_points_and_jacobians(joint_positions_rad, self._frame_ids)
        return self._keep_out.rows(
            positions,
            jacobians,
            dt_s,
            self._body_pose_in_world,
            previous_body_pose_in_world,
            velocity_dt_s,
        )

    def _solve(
        self, hessian: FloatArray, gradient: FloatArray, bounds: _Bounds, scale: float
    ) -> Solved | Failed:
        solver = self._solver
        low, high, rows, row_low = bounds.low, bounds.high, bounds.rows, bounds.row_low
        row_high = np.full(row_low.shape, INFINITY)
        has_rows = rows.shape[0] > 0
        started = time.perf_counter()
        if self._initialised:
            if has_rows:
                solver.update(H=hessian, g=gradient, C=rows, l=row_low, u=row_high, l_box=low, u_box=high)
            else:
                solver.update(H=hessian, g=gradient, l_box=low, u_box=high)
        else:
            matrices = (rows, row_low, row_high) if has_rows else (None, None, None)
            solver.init(hessian, gradient, None, None, *matrices, low, high)
            self._initialised = True
        solver.solve()
        elapsed_s = time.perf_counter() - started
        result = solver.results
        status = result.info.status
        velocities = np.array(result.x, dtype=np.float64)
        if elapsed_s > self._settings.time_limit_s:
            return Failed(LimitReason.QP_TIME_LIMIT)
        capped = status == proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED
        if capped and result.info.pri_res <= _FEASIBLE_RESIDUAL and result.info.dua_res <= _NEAR_OPTIMAL:
            # The tolerances above are tight for exactness, not for safety: a capped iterate inside its
            # constraints and near the optimum (a face corner can slow the last digits) is used.
            status = proxqp.QPSolverOutput.PROXQP_SOLVED
        if status != proxqp.QPSolverOutput.PROXQP_SOLVED:
            # A failed solve leaves a bad warm start: the next tick starts cold.
            self._restart_solver()
            if status == proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED:
                # ProxQP rarely certifies infeasibility within a small cap: an iterate still outside
                # its constraints is reported as the likelier cause.
                outside = float(result.info.pri_res) > _INFEASIBLE_RESIDUAL
                return Failed(LimitReason.QP_INFEASIBLE if outside else LimitReason.QP_MAX_ITERATIONS)
            if status in (
                proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE,
                proxqp.QPSolverOutput.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE,
            ):
                return Failed(LimitReason.QP_INFEASIBLE)
            return Failed(LimitReason.QP_FAILED)
        if not np.isfinite(velocities).all():
            self._restart_solver()
            return Failed(LimitReason.QP_FAILED)
        return Solved(velocities, int(result.info.iter), scale, bounds, "proxqp")


def _active(velocities: FloatArray, bounds: _Bounds) -> tuple[str, ...]:
    """The constraints met at ``velocities``, named after what set each bound."""
    low, high, safe_low, safe_high, cap, rows, row_low = bounds[:7]
    active: list[str] = []
    at_low = velocities <= low + _ACTIVE_TOLERANCE
    at_high = velocities >= high - _ACTIVE_TOLERANCE
    for j in np.flatnonzero(at_low | at_high).tolist():
        bound, safe = (low[j], safe_low[j]) if at_low[j] else (high[j], safe_high[j])
        if bound != safe:
            kind = "acceleration"
        elif abs(safe) >= cap[j]:
            kind = "joint_speed"
        else:
            kind = "joint_limit"
        active.append(f"{kind}:{j + 1}")
    if rows.shape[0]:
        slack = rows @ velocities - row_low
        names = bounds.keep_out.row_names(bounds.row_faces)
        active.extend(names[k] for k in np.flatnonzero(slack <= _ACTIVE_TOLERANCE).tolist())
    return tuple(active)
