"""The attach gesture's pointer, once per tick: a ray from the head or the gaze, or none.

``control.attach.pointer`` says what points: ``head``, the body pose's forward axis (+x of E_H:
``inputs.body`` tracks the head, with the head frame's x forward), or ``gaze``, the newest ray of the
gaze source (``inputs.gaze``). Either way the ray goes through the one rule every source goes through
here: it is used only while its source is fresh and healthy (the head: the body pose the tick may use;
the gaze: younger than ``pointer_max_age_s`` on the daemon clock, from receipt, and its adapter
reporting no problem), finite, and of unit direction (renormalised; a direction that is not about unit
length was not a direction). A source that raises is not a ray, never an exception in the loop.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from adapters.base import GazeSource
from common.rotations import RigidPose, Vec3
from daemon.config.attach import Pointer

log = logging.getLogger("bodylink.pointer")
_UNIT_TOLERANCE = 0.01  # the adapter normalised it; more than rounding away is a wrong value


@dataclass(frozen=True, slots=True)
class PointerRay:
    """A ray in W.

    Attributes:
        origin_in_world: where it starts [m].
        direction_in_world: where it points, unit length.
    """

    origin_in_world: Vec3
    direction_in_world: Vec3


class PointerReader:
    """Reads the tick's pointer ray.

    Args:
        pointer: what points (``none``, ``head``, ``gaze``).
        gaze: the gaze source (``pointer: gaze``), None otherwise.
        max_age_s: an older gaze ray is not used [s].
    """

    def __init__(self, pointer: Pointer, gaze: GazeSource | None, max_age_s: float) -> None:
        if pointer == "gaze" and gaze is None:
            raise ValueError("pointer 'gaze' needs a gaze source (inputs.gaze)")
        self.pointer: Pointer = pointer
        self._gaze = gaze
        self._max_age_s = max_age_s
        self.rejected = 0  # gaze rays read but not used: not finite, not unit, or the source raised
        self.source_errors = 0

    def read(self, now_s: float, body_pose_in_world: RigidPose | None) -> PointerRay | None:
        """This tick's ray, or None (no pointer, or none usable now).

        Args:
            now_s: the tick's daemon time [s].
            body_pose_in_world: the body pose the tick may use (None when it may use none).
        """
        if self.pointer == "head":
            if body_pose_in_world is None:
                return None
            return PointerRay(body_pose_in_world.position, body_pose_in_world.rotation[:, 0])
        if self.pointer == "none" or self._gaze is None:
            return None
        try:
            sample = self._gaze.latest(now_s)
            health = self._gaze.health(now_s)
        except Exception:  # an adapter's failure is no ray, never an exception in the loop
            self.source_errors += 1
            if self.source_errors == 1:
                log.exception("the gaze source failed; the attach gesture has no ray")
            return None
        if sample is None or health is not None or not now_s - sample.receive_time_s <= self._max_age_s:
            return None
        origin = np.asarray(sample.origin_in_world, dtype=np.float64)
        direction = np.asarray(sample.direction_in_world, dtype=np.float64)
        if origin.shape != (3,) or direction.shape != (3,):
            self.rejected += 1
            return None
        norm = math.sqrt(float(direction @ direction))
        if not (np.all(np.isfinite(origin)) and abs(norm - 1.0) <= _UNIT_TOLERANCE):
            self.rejected += 1
            return None
        return PointerRay(origin, direction / norm)
