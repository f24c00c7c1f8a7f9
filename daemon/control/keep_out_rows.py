"""The QP servo's keep-out rows: arm points against boxes fixed in W and boxes attached to the body.

One row per (arm point, box) pair, in a fixed order (the fixed pairs, then the body pairs, each point
by point; all pairs computed together, with array operations), so that the solver's constraint count
never changes and its warm start stays valid. A pair whose point is farther than
``activation_distance_m`` from the box grown by the point's radius is a free row (lower bound ``-inf``);
a near one is a discrete velocity damper on the face the point is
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

from common.arrays import FloatArray, IntArray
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


class KeepOutRows:
    """The rows of every (arm point, box) pair, fixed boxes first, computed for all pairs at once.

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
        fixed_pairs, fixed_low, fixed_high = _grown(fixed_boxes, radii_m)
        body_pairs, body_low, body_high = _grown(body_boxes, radii_m)
        pairs = fixed_pairs + body_pairs
        self.count = len(pairs)
        self.has_body_boxes = bool(body_boxes)
        self._fixed_count = len(fixed_pairs)
        self._point_of_pair = np.array([point for point, _ in pairs], dtype=np.intp)
        self._low = np.concatenate((fixed_low, body_low))
        self._high = np.concatenate((fixed_high, body_high))
        # Each pair's row name per face (FACE_NAMES order), made once: keep_out:<box>:<frame>:<face>
        # for a fixed box, body_box:<box>:<frame>:<face> for a body box.
        self._names = [
            [f"{kind}:{box}:{frames[point]}:{face}" for face in FACE_NAMES]
            for kind, group in (("keep_out", fixed_pairs), ("body_box", body_pairs))
            for point, box in group
        ]
        self._activation_m = activation_distance_m
        self._gamma = gamma
        self._free_low = np.full(self.count, -INFINITY)
        self._no_faces = np.full(self.count, -1, dtype=np.intp)
        self._row_numbers = np.arange(self.count)

    def rows(
        self,
        positions_in_world: FloatArray,
        jacobians_in_world: FloatArray,
        dt_s: float,
        body_pose_in_world: RigidPose | None,
        previous_body_pose_in_world: RigidPose | None,
        velocity_dt_s: float,
    ) -> tuple[FloatArray, FloatArray, IntArray]:
        """The rows ``n . J_p`` (count x n) and their lower bounds [m/s] (free rows: 0 and ``-INFINITY``),
        with each row's face (a FACE_NAMES index; -1 for a free row: see :meth:`row_names`).

        Args:
            positions_in_world: the arm points' positions in W [m], P x 3.
            jacobians_in_world: their 3 x n position Jacobians in W, P x 3 x n.
            dt_s: the tick [s] the damper closes ``gamma`` of the gap in (> 0).
            body_pose_in_world: T_{W -> E_H} this tick; needed when there are body boxes.
            previous_body_pose_in_world: T_{W -> E_H} the tick before (None: the box is still).
            velocity_dt_s: the time between the two body poses [s]; 0: the box is still.
        """
        joint_count = jacobians_in_world.shape[2]
        rows = np.zeros((self.count, joint_count))
        # Copies of templates made once (np.full costs several times a copy on arrays this small).
        row_low = self._free_low.copy()
        row_faces = self._no_faces.copy()
        if not self.count:
            return rows, row_low, row_faces
        positions = positions_in_world[self._point_of_pair]  # each pair's point, in W
        in_box_frame = positions.copy()  # ... and in its box's frame: W for a fixed box, E_H for a body box
        fixed = self._fixed_count
        if self.has_body_boxes:
            if body_pose_in_world is None:
                raise ValueError("body boxes need the body pose")
            # p_B = R^T (p_W - t), row by row.
            in_box_frame[fixed:] = (
                positions[fixed:] - body_pose_in_world.position
            ) @ body_pose_in_world.rotation
        separations = np.empty((self.count, 6))
        separations[:, 0::2] = self._low - in_box_frame  # x_min, y_min, z_min: outside below the low corner
        separations[:, 1::2] = in_box_frame - self._high
        gaps = separations.max(axis=1)
        near = (gaps <= self._activation_m).nonzero()[0]
        if not near.size:
            return rows, row_low, row_faces
        near_faces = separations[near].argmax(axis=1)  # the face of the largest separation
        axes = near_faces // 2
        # A max face's outward normal is +axis, a min face's -axis.
        signs = 2.0 * (near_faces & 1) - 1.0
        # The outward normals in W: +-e_k for a fixed box, +-R e_k (R's column k) for a body box.
        normals = np.zeros((near.size, 3))
        normals[self._row_numbers[: near.size], axes] = signs
        bounds = -self._gamma * gaps[near] / dt_s
        body = (near >= fixed).nonzero()[0]
        if body.size:
            assert body_pose_in_world is not None  # checked above
            # Column k of R is row k of R^T: the body's axis k in W.
            normals[body] = signs[body, None] * body_pose_in_world.rotation.T[axes[body]]
            previous = previous_body_pose_in_world
            if previous is not None and velocity_dt_s > 0.0:  # else: no time since it, the box is still
                # The body-fixed points where the arm points are, from where the previous pose had
                # them: the velocity of the box's surface there [m/s].
                in_body = in_box_frame[near[body]]
                was_at = in_body @ previous.rotation.T + previous.position
                face_velocities = (positions[near[body]] - was_at) / velocity_dt_s
                bounds[body] += (normals[body] * face_velocities).sum(axis=1)
        # n_k . J_k for each near pair k: a batch of 1 x 3 by 3 x n products.
        rows[near] = (normals[:, None, :] @ jacobians_in_world[self._point_of_pair[near]])[:, 0, :]
        row_low[near] = bounds
        row_faces[near] = near_faces
        return rows, row_low, row_faces

    def row_names(self, row_faces: IntArray) -> list[str]:
        """The rows' names (``keep_out:<box>:<frame>:<face>``, ``body_box:...``; "" for a free row),
        from the faces :meth:`rows` gave: made when asked (tests, benchmarks), not every tick."""
        return [self._names[k][face] if face >= 0 else "" for k, face in enumerate(row_faces.tolist())]
