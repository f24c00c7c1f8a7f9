"""The QP servo's keep-out rows: arm points against boxes fixed in W and boxes attached to the body.

One row per (arm point, box) pair, in a fixed order (the fixed pairs, then the body pairs, each point
by point), so that the solver's constraint count never changes and its warm start stays valid. A pair
whose point is farther than ``activation_distance_m`` from the box grown by the point's radius is a
free row (lower bound ``-inf``); a near one is a discrete velocity damper on the face the point is
outside of with the largest separation ``d`` [m], outward normal ``n`` in W:

    n . (J_p qdot) >= -gamma d / dt + n . v_face

``v_face`` is zero for a box fixed in W. A body box is axis-aligned in the tracked body's frame E_H
(``control.qp.body_boxes``): the separations and the face are found in E_H, from the point's
coordinates there ``p_B = R^T (p_W - t)``, the normal is ``n = R (+-e_k)``, and ``v_face`` [m/s] is
the velocity of the body-fixed point at ``p_B`` between the previous tick's body pose and this one's,
``(T_now p_B - T_prev p_B) / dt``: the point may close on the moving face by ``gamma`` of the gap per
tick, and must move away as fast as the face comes.
"""

from __future__ import annotations

import numpy as np

from common.arrays import FloatArray
from common.rotations import RigidPose
from daemon.control.allowed_space import FACE_NAMES, Box

INFINITY = 1e20  # ProxQP's "no bound"


def _grown(
    boxes: tuple[Box, ...], radii_m: list[float]
) -> tuple[list[tuple[int, int]], FloatArray, FloatArray]:
    """The (point, box) pairs and each pair's box grown by the point's radius (low and high corners)."""
    pairs = [(p, b) for p in range(len(radii_m)) for b in range(len(boxes))]
    low = np.array([boxes[b].min_m - radii_m[p] for p, b in pairs]).reshape(len(pairs), 3)
    high = np.array([boxes[b].max_m + radii_m[p] for p, b in pairs]).reshape(len(pairs), 3)
    return pairs, low, high


def _nearest_faces(positions: FloatArray, low: FloatArray, high: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per row of ``positions`` [m]: the face (FACE_NAMES index) of the largest separation and that
    separation [m] (negative inside the grown box)."""
    separations = np.empty((positions.shape[0], 6))
    separations[:, 0::2] = low - positions  # x_min, y_min, z_min: outside below the low corner
    separations[:, 1::2] = positions - high
    # The largest separation is the one at the argmax (the same number): two reductions, no gather.
    return separations.argmax(axis=1), separations.max(axis=1)


class KeepOutRows:
    """The rows of every (arm point, box) pair, fixed boxes first.

    Args:
        frames: the arm points' frame names (for the row names).
        radii_m: the arm points' radii [m].
        fixed_boxes: the boxes fixed in W (``safety.keep_out_boxes_in_world``).
        body_boxes: the boxes in the body frame E_H (``control.qp.body_boxes``).
        activation_distance_m: a pair this close to its grown box gets its row [m].
        gamma: the share of the gap a point may close per tick.
    """

    def __init__(
        self,
        frames: tuple[str, ...],
        radii_m: list[float],
        fixed_boxes: tuple[Box, ...],
        body_boxes: tuple[Box, ...],
        activation_distance_m: float,
        gamma: float,
    ) -> None:
        self._fixed_pairs, self._fixed_low, self._fixed_high = _grown(fixed_boxes, radii_m)
        self._body_pairs, self._body_low, self._body_high = _grown(body_boxes, radii_m)
        # Each pair's row name per face (FACE_NAMES order), made once rather than every tick.
        self._fixed_names = [
            [f"keep_out:{box}:{frames[point]}:{face}" for face in FACE_NAMES]
            for point, box in self._fixed_pairs
        ]
        self._body_names = [
            [f"body_box:{box}:{frames[point]}:{face}" for face in FACE_NAMES]
            for point, box in self._body_pairs
        ]
        self._activation_m = activation_distance_m
        self._gamma = gamma
        self.count = len(self._fixed_pairs) + len(self._body_pairs)
        self.has_body_boxes = bool(body_boxes)

    def rows(
        self,
        points: list[tuple[FloatArray, FloatArray]],
        joint_count: int,
        dt_s: float,
        body_pose_in_world: RigidPose | None,
        previous_body_pose_in_world: RigidPose | None,
        velocity_dt_s: float,
    ) -> tuple[FloatArray, FloatArray, list[str]]:
        """The rows ``n . J_p`` and their lower bounds [m/s], with their names (free rows: ``-inf``, "").

        Args:
            points: each arm point's position in W [m] and 3 x n position Jacobian in W.
            joint_count: n.
            dt_s: the tick [s] the damper closes ``gamma`` of the gap in (> 0).
            body_pose_in_world: T_{W -> E_H} this tick; needed when there are body boxes.
            previous_body_pose_in_world: T_{W -> E_H} the tick before (None: the box is still).
            velocity_dt_s: the time between the two body poses [s]; 0: the box is still.
        """
        rows = np.zeros((self.count, joint_count))
        row_low = np.full(self.count, -INFINITY)
        names = [""] * self.count
        if self._fixed_pairs:
            positions = np.array([points[p][0] for p, _ in self._fixed_pairs])
            faces, gaps = _nearest_faces(positions, self._fixed_low, self._fixed_high)
            for k in np.flatnonzero(gaps <= self._activation_m).tolist():
                point = self._fixed_pairs[k][0]
                face = int(faces[k])
                sign = 1.0 if face % 2 else -1.0  # a max face's outward normal is +axis, a min face's -axis
                rows[k] = sign * points[point][1][face // 2]
                row_low[k] = -self._gamma * float(gaps[k]) / dt_s
                names[k] = self._fixed_names[k][face]
        if self._body_pairs:
            if body_pose_in_world is None:
                raise ValueError("body boxes need the body pose")
            self._body_rows(
                points, dt_s, body_pose_in_world, previous_body_pose_in_world, velocity_dt_s,
                rows, row_low, names,
            )  # fmt: skip
        return rows, row_low, names

    def _body_rows(
        self,
        points: list[tuple[FloatArray, FloatArray]],
        dt_s: float,
        pose: RigidPose,
        previous: RigidPose | None,
        velocity_dt_s: float,
        rows: FloatArray,
        row_low: FloatArray,
        names: list[str],
    ) -> None:
        offset = len(self._fixed_pairs)
        rotation, origin = pose.rotation, pose.position
        positions_in_world = np.array([points[p][0] for p, _ in self._body_pairs])
        # p_B = R^T (p_W - t), row by row.
        positions_in_body = (positions_in_world - origin) @ rotation
        faces, gaps = _nearest_faces(positions_in_body, self._body_low, self._body_high)
        near = np.flatnonzero(gaps <= self._activation_m).tolist()
        face_velocities = None  # no previous pose, or no time since it: the box is still
        if near and previous is not None and velocity_dt_s > 0.0:
            # The body-fixed points where the arm points are, from where the previous pose had them:
            # the velocity of the box's surface there [m/s].
            was_at = positions_in_body @ previous.rotation.T + previous.position
            face_velocities = (positions_in_world - was_at) / velocity_dt_s
        for k in near:
            point = self._body_pairs[k][0]
            face = int(faces[k])
            sign = 1.0 if face % 2 else -1.0
            normal_in_world = sign * rotation[:, face // 2]
            bound = -self._gamma * float(gaps[k]) / dt_s
            if face_velocities is not None:
                bound += float(normal_in_world @ face_velocities[k])
            rows[offset + k] = normal_in_world @ points[point][1]
            row_low[offset + k] = bound
            names[offset + k] = self._body_names[k][face]
