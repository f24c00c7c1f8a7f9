"""The allowed space in the world frame W: the workspace box minus the keep-out boxes around the user.

The control law is given an :class:`AllowedSpace` and clamps its desired point into it (a stage of the law,
not a call into the safety layer); the output limiter (``daemon.limit.workspace``) keeps the effector
itself inside, on the same boxes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.reasons import keep_out_face, workspace_face
from common.rotations import Vec3
from daemon.config.safety import BoxConfig, SafetyConfig

FACE_NAMES = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")


@dataclass(frozen=True, eq=False)
class Box:
    """An axis-aligned box in W; ``min_m < max_m`` on every axis [m].

    Attributes:
        min_m: the lowest corner [m], shape (3,).
        max_m: the highest corner [m], shape (3,).
    """

    min_m: Vec3
    max_m: Vec3
    _low: tuple[float, ...] = field(init=False, repr=False)
    _high: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        low = np.array(self.min_m, dtype=np.float64).reshape(-1)
        high = np.array(self.max_m, dtype=np.float64).reshape(-1)
        if low.shape != (3,) or high.shape != (3,):
            raise ValueError(f"a box needs 3 coordinates per corner, got {low.shape} and {high.shape}")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low < high)):
            raise ValueError(f"box min_m {low.tolist()} must be finite and below max_m {high.tolist()}")
        low.setflags(write=False)
        high.setflags(write=False)
        object.__setattr__(self, "min_m", low)
        object.__setattr__(self, "max_m", high)
        # The corners as floats too: the every-tick test of a 3-vector is cheaper without numpy.
        object.__setattr__(self, "_low", tuple(low.tolist()))
        object.__setattr__(self, "_high", tuple(high.tolist()))

    @classmethod
    def from_config(cls, config: BoxConfig) -> Box:
        return cls(np.array(config.min_m), np.array(config.max_m))

    def contains(self, point_in_world: Vec3) -> bool:
        """True when the point is strictly inside (a point on a face is not inside)."""
        x, y, z = np.asarray(point_in_world, dtype=np.float64).tolist()
        return self.holds(x, y, z)

    def holds(self, x: float, y: float, z: float) -> bool:
        """:meth:`contains` for a point given as floats."""
        (x0, y0, z0), (x1, y1, z1) = self._low, self._high
        return x0 < x < x1 and y0 < y < y1 and z0 < z < z1

    def closed_holds(self, x: float, y: float, z: float) -> bool:
        """True when the point is inside or on a face."""
        (x0, y0, z0), (x1, y1, z1) = self._low, self._high
        return x0 <= x <= x1 and y0 <= y <= y1 and z0 <= z <= z1


@dataclass(frozen=True)
class AllowedSpace:
    """The workspace box and the keep-out boxes, in W [m].

    Attributes:
        workspace: the box the effector stays in.
        keep_out: boxes the effector never enters.
    """

    workspace: Box
    keep_out: tuple[Box, ...]

    @classmethod
    def from_config(cls, safety: SafetyConfig) -> AllowedSpace:
        return cls(
            Box.from_config(safety.workspace_box_in_world),
            tuple(Box.from_config(box) for box in safety.keep_out_boxes_in_world),
        )

    def clamp(self, point_in_world: Vec3) -> tuple[Vec3, tuple[str, ...]]:
        """The allowed point nearest ``point_in_world`` [m], and the reasons that acted."""
        return clamp_point_to_allowed(point_in_world, self.workspace, self.keep_out)


def clamp_point_to_allowed(
    point_in_world: Vec3, workspace: Box, keep_out: tuple[Box, ...]
) -> tuple[Vec3, tuple[str, ...]]:
    """Clamp a desired point into the workspace box and push it out of every keep-out box.

    A point inside a keep-out box goes to the nearest of its faces that lies in the workspace and outside
    the other keep-out boxes (the nearest face overall if none does). Boxes can overlap, so this repeats
    until no box holds the point, a bounded number of times.

    Returns:
        The allowed point [m] and the reasons (``workspace:<face>``, ``keep_out:<k>:<face>``) that acted.
    """

    def acceptable(candidate: Vec3) -> bool:
        """In the workspace (faces included) and strictly inside no keep-out box; NaN is not."""
        x, y, z = candidate.tolist()
        return workspace.closed_holds(x, y, z) and not any(box.holds(x, y, z) for box in keep_out)

    point = np.array(point_in_world, dtype=np.float64).reshape(3)
    if acceptable(point):
        return point, ()  # the usual tick: already allowed
    reasons: dict[str, None] = {}
    for axis in range(3):
        if point[axis] < workspace.min_m[axis]:
            point[axis] = workspace.min_m[axis]
            reasons[workspace_face(FACE_NAMES[2 * axis])] = None
        elif point[axis] > workspace.max_m[axis]:
            point[axis] = workspace.max_m[axis]
            reasons[workspace_face(FACE_NAMES[2 * axis + 1])] = None

    for _ in range(len(keep_out) + 1):
        inside = [(k, box) for k, box in enumerate(keep_out) if box.contains(point)]
        if not inside:
            break
        index, box = inside[0]
        depths = np.array(
            [point[0] - box.min_m[0], box.max_m[0] - point[0], point[1] - box.min_m[1],
             box.max_m[1] - point[1], point[2] - box.min_m[2], box.max_m[2] - point[2]]
        )  # fmt: skip
        candidates = []
        for face_index in np.argsort(depths, kind="stable").tolist():
            candidate = point.copy()
            axis = face_index // 2
            candidate[axis] = box.min_m[axis] if face_index % 2 == 0 else box.max_m[axis]
            candidates.append((face_index, candidate))
        face_index, point = next(((f, c) for f, c in candidates if acceptable(c)), candidates[0])
        reasons[keep_out_face(index, FACE_NAMES[face_index])] = None
    return point, tuple(reasons)
