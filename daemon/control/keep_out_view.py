"""What the QP servo keeps apart, as the state shows it: every keep-out box and every arm point, in W.

The AR display and the viewers draw the boxes and the spheres around the arm points; a test reads them
back from the state stream to check, tick by tick, that no point is inside a box. A box fixed in W is
shown as configured (its axes are W's); a body box (``control.qp.body_boxes``) is shown where the
body pose places it: its centre and axes in W. The boxes are shown as configured, not grown by the
points' radii: each point carries its own radius.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.arrays import FloatArray
from common.rotations import RigidPose, matrix_to_quat
from daemon.control.allowed_space import Box
from daemon.control.robot_model import RobotModel


@dataclass(frozen=True, slots=True)
class PlacedBox:
    """A keep-out box this tick: ``kind`` fixed or body, its ``index`` in its config list, its centre in
    W [m], its axes in W (``quat_xyzw``) and its half extents along them [m]."""

    kind: str
    index: int
    center_in_world: FloatArray
    quat_xyzw: FloatArray
    half_extents_m: FloatArray


@dataclass(frozen=True, slots=True)
class PlacedPoint:
    """An arm point this tick: its frame, its position in W [m] and its radius [m]."""

    frame: str
    position_in_world: FloatArray
    radius_m: float


@dataclass(frozen=True, slots=True)
class KeepOutView:
    boxes: tuple[PlacedBox, ...]
    arm_points: tuple[PlacedPoint, ...]


_IDENTITY_XYZW = np.array([0.0, 0.0, 0.0, 1.0])


def placed_fixed_boxes(boxes: tuple[Box, ...]) -> tuple[PlacedBox, ...]:
    """The boxes fixed in W as the state shows them (the same every tick: made once)."""
    return tuple(
        PlacedBox("fixed", k, (box.min_m + box.max_m) / 2.0, _IDENTITY_XYZW, (box.max_m - box.min_m) / 2.0)
        for k, box in enumerate(boxes)
    )


def place_keep_out(
    model: RobotModel,
    frames: tuple[str, ...],
    frame_ids: tuple[int, ...],
    radii_m: tuple[float, ...],
    fixed_boxes: tuple[PlacedBox, ...],
    body_boxes: tuple[Box, ...],
    joint_positions_rad: FloatArray,
    body_pose_in_world: RigidPose | None,
) -> KeepOutView:
    """The fixed boxes (:func:`placed_fixed_boxes`), the body boxes at ``body_pose_in_world`` (left
    out while it is None) and the arm points at ``joint_positions_rad`` [rad]."""
    boxes = list(fixed_boxes)
    if body_pose_in_world is not None:
        quat = matrix_to_quat(body_pose_in_world.rotation)
        for k, box in enumerate(body_boxes):
            center = body_pose_in_world.transform_point((box.min_m + box.max_m) / 2.0)
            boxes.append(PlacedBox("body", k, center, quat, (box.max_m - box.min_m) / 2.0))
    positions = model.frame_positions(joint_positions_rad, frame_ids)
    points = tuple(
        PlacedPoint(frame, position, radius)
        for frame, position, radius in zip(frames, positions, radii_m, strict=True)
    )
    return KeepOutView(tuple(boxes), points)
