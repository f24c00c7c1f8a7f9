"""One trial of the positioning task: targets one at a time, validated by dwelling in tolerance.

"Each target reaching was acknowledged when the robot stood at least 1 second inside a 2 cm radius
tolerance sphere." The robot effector counts, not the desired point. Completion time runs from the
target's appearance to its validation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.rotations import Vec3, norm


@dataclass(frozen=True, slots=True)
class TargetResult:
    """Attributes:
    index: position of the target in the trial (0-based).
    position_in_world: target center [m].
    reached: whether it was validated.
    appeared_s / reached_s: daemon times [s] (reached_s None if not reached).
    """

    index: int
    position_in_world: tuple[float, float, float]
    reached: bool
    appeared_s: float
    reached_s: float | None

    @property
    def completion_time_s(self) -> float | None:
        return None if self.reached_s is None else self.reached_s - self.appeared_s


class Trial:
    """Presents the targets in order and validates each one.

    Args:
        targets_in_world: target positions in order, shape (n, 3) [m].
        tolerance_m: radius of the tolerance sphere [m].
        dwell_s: how long the effector must stay inside without leaving [s].
    """

    def __init__(self, targets_in_world: NDArray[np.float64], tolerance_m: float, dwell_s: float) -> None:
        self.targets_in_world = np.asarray(targets_in_world, dtype=np.float64)
        self.tolerance_m = tolerance_m
        self.dwell_s = dwell_s
        self.results: list[TargetResult] = []
        self._index = 0
        self._appeared_s: float | None = None
        self._inside_since_s: float | None = None

    @property
    def done(self) -> bool:
        return self._index >= len(self.targets_in_world)

    @property
    def current_index(self) -> int | None:
        return None if self.done else self._index

    @property
    def current_target(self) -> Vec3 | None:
        return None if self.done else self.targets_in_world[self._index].copy()

    def update(self, now_s: float, effector_position_in_world: Vec3) -> TargetResult | None:
        """Feed the measured effector position at ``now_s``; returns the result when a target is reached."""
        if self.done:
            return None
        if self._appeared_s is None:
            self._appeared_s = now_s
        target = self.targets_in_world[self._index]
        inside = norm(effector_position_in_world - target) <= self.tolerance_m
        if not inside:
            self._inside_since_s = None
            return None
        if self._inside_since_s is None:
            self._inside_since_s = now_s
        if now_s - self._inside_since_s + 1e-9 < self.dwell_s:
            return None
        result = TargetResult(
            self._index, (float(target[0]), float(target[1]), float(target[2])), True, self._appeared_s, now_s
        )
        self._advance(result, now_s)
        return result

    def overdue(self, now_s: float, time_limit_s: float | None) -> bool:
        """The current target has been shown ``time_limit_s`` [s] or longer without being validated
        (never with no limit, no target left, or before the target's first update)."""
        appeared_s = self._appeared_s
        if time_limit_s is None or self.done or appeared_s is None:
            return False
        return now_s - appeared_s + 1e-9 >= time_limit_s

    def miss(self, now_s: float) -> TargetResult:
        """Give the current target up at ``now_s`` [s] (a session's ``target_time_limit_s``): its result,
        not reached, and the next target appears now, as after a validation. The caller checks there
        is a current target (:attr:`done` false)."""
        index = self._index
        target = self.targets_in_world[index]
        appeared_s = now_s if self._appeared_s is None else self._appeared_s
        result = TargetResult(
            index, (float(target[0]), float(target[1]), float(target[2])), False, appeared_s, None
        )
        self._advance(result, now_s)
        return result

    def _advance(self, result: TargetResult, now_s: float) -> None:
        """The current target is done with (reached or missed): the next appears now, no dwell carried."""
        self.results.append(result)
        self._index += 1
        self._appeared_s = now_s
        self._inside_since_s = None

    def unreached(self, now_s: float) -> list[TargetResult]:
        """Results for the targets not reached (the current one and those never shown), at the end."""
        pending = []
        for index in range(self._index, len(self.targets_in_world)):
            target = self.targets_in_world[index]
            appeared = self._appeared_s if index == self._index and self._appeared_s is not None else now_s
            position = (float(target[0]), float(target[1]), float(target[2]))
            pending.append(TargetResult(index, position, False, appeared, None))
        return pending
