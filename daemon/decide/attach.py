"""The attach gesture: a pointer that rests on the effector for ``control.attach.dwell_s`` attaches.

Pure geometry and a dwell timer, on the tick's own time (no clock is read). The ray is "on the
effector" when the effector lies in front of the ray's origin and either within ``cone_deg`` of the
ray, seen from the origin, or within ``radius_m`` of the ray's line (so that an effector close to the
face is not a needle's eye). The dwell counts while the ray stays on and the gesture may act (the arm
armed, the link detached); a tick with no usable ray, or off the effector, starts it again. Its
progress (0 to 1) is in the state message, so that the headset can fill a ring around the effector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.rotations import Vec3
from daemon.config.attach import AttachConfig
from daemon.sense.pointer import PointerRay


@dataclass(frozen=True, slots=True)
class RayToPoint:
    """Where a point is with respect to a ray.

    Attributes:
        angle_rad: between the ray and the direction from its origin to the point [rad].
        distance_m: from the point to the ray's line (its foot in front of the origin) [m].
        in_front: the point is ahead of the origin (along the ray), not behind it.
    """

    angle_rad: float
    distance_m: float
    in_front: bool


def ray_to_point(ray: PointerRay, point_in_world: Vec3) -> RayToPoint:
    """The angle and the distance of ``point_in_world`` [m] from ``ray`` (its direction unit)."""
    offset = np.asarray(point_in_world, dtype=np.float64) - ray.origin_in_world
    along = float(offset @ ray.direction_in_world)
    distance = float(np.linalg.norm(offset))
    if distance == 0.0:
        return RayToPoint(0.0, 0.0, True)
    # From the perpendicular part, not sqrt(d^2 - along^2): exact near the ray, where it matters.
    across = float(np.linalg.norm(offset - along * ray.direction_in_world))
    angle = math.atan2(across, along)
    return RayToPoint(angle, across, along > 0.0)


def on_point(where: RayToPoint, cone_rad: float, radius_m: float) -> bool:
    """The ray points at the point: in front, and within the cone or the radius."""
    return where.in_front and (where.angle_rad <= cone_rad or where.distance_m <= radius_m)


@dataclass(frozen=True, slots=True)
class GestureView:
    """The gesture this tick, for the state message.

    Attributes:
        on_effector: the pointer's ray is on the effector.
        progress: the dwell so far over ``dwell_s``, 0 to 1 (0 while the gesture cannot act).
        angle_rad: the ray's angle from the effector [rad]; None with no ray.
        attached_now: the dwell completed this tick: attach.
    """

    on_effector: bool
    progress: float
    angle_rad: float | None
    attached_now: bool


NO_GESTURE = GestureView(False, 0.0, None, False)
"""No ray, no dwell."""


class AttachGesture:
    """The dwell timer of the attach gesture.

    Args:
        config: ``control.attach`` (dwell, cone, radius).
    """

    def __init__(self, config: AttachConfig) -> None:
        self._dwell_s = config.dwell_s
        self._cone_rad = config.cone_rad
        self._radius_m = config.radius_m
        self._on_since_s: float | None = None

    def update(
        self, ray: PointerRay | None, effector_position_in_world: Vec3, now_s: float, may_attach: bool
    ) -> GestureView:
        """Advance the dwell to ``now_s`` [s].

        Args:
            ray: the tick's pointer ray, None when there is none usable.
            effector_position_in_world: the effector [m].
            now_s: the tick's daemon time [s].
            may_attach: the gesture can act now (armed, the link detached); otherwise it only reports.
        """
        if ray is None:
            self._on_since_s = None
            return NO_GESTURE
        where = ray_to_point(ray, effector_position_in_world)
        on = on_point(where, self._cone_rad, self._radius_m) and bool(
            np.all(np.isfinite(effector_position_in_world))
        )
        if not (on and may_attach):
            self._on_since_s = None
            return GestureView(on, 0.0, where.angle_rad, False)
        if self._on_since_s is None:
            self._on_since_s = now_s
        held_s = now_s - self._on_since_s
        if held_s + 1e-9 >= self._dwell_s:  # a dwell of N ticks ends on its Nth tick, not one after
            self._on_since_s = None
            return GestureView(True, 1.0, where.angle_rad, True)
        return GestureView(True, held_s / self._dwell_s, where.angle_rad, False)
