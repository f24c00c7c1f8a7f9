"""The loopback arm: integrates the commanded joint velocities, like a real velocity-controlled arm.

It is not a perfect follower, so that the servo is tested against something realistic:

- ``latency_s``: a command takes effect this long after it was sent (transport + the robot's own
  command cycle);
- ``lag_s``: the joint velocity loop is first order, ``dv/dt = (v_cmd - v) / lag``;
- revolute joints stop at their position limits, as the firmware would stop them;
- like a Kinova Gen3, the last command stays in force until replaced or stopped.

Faults can be injected as they happen on a real arm (:meth:`FakeRobot.inject_fault`: the robot
reports a fault and stops; :meth:`freeze_feedback`: the feedback stops updating; :meth:`fail_next`:
the next read or send raises like a dropped connection; ``stop_hang_s``: ``stop()`` blocks like an
RPC to an unreachable arm). Every method may be called from any thread (the watchdog stops the arm
from its own thread).

Time is pulled, not pushed: every call passes the daemon clock and the arm integrates exactly (the
first-order response has a closed form over each interval of constant command) up to that instant,
so the result does not depend on how often it is asked.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable

import numpy as np

from adapters.base import (
    AdapterInitError,
    AdapterOperationError,
    JointFeedback,
    RobotDescription,
)
from adapters.loopback.config import FakeRobotConfig
from adapters.registry import AdapterContext
from common.arrays import FloatArray

# The quick path (:meth:`FakeRobot._integrate_clear_of_limits`) needs every joint this much inside
# its limits, so that rounding in the closed form can never carry one past a limit it let through [rad].
LIMIT_CHECK_MARGIN_RAD = 1e-9


class FakeRobot:
    """A simulated joint-velocity-controlled arm.

    Args:
        description: joint count, limits and start pose of the arm.
        lag_s: time constant of the joint velocity response [s] (0: instantaneous).
        latency_s: delay from command to effect [s].
        start_time_s: daemon time at which the arm starts, at rest [s].
        now_s: the daemon clock, so that ``stop()`` (which takes no time) acts at the right instant.
    """

    def __init__(
        self,
        description: RobotDescription,
        lag_s: float,
        latency_s: float,
        start_time_s: float = 0.0,
        now_s: Callable[[], float] | None = None,
    ) -> None:
        self.description = description
        self._now_s = now_s
        self.lag_s = lag_s
        self.latency_s = latency_s
        self._t_s = start_time_s
        self._positions_rad = np.array(description.start_joint_positions_rad, dtype=np.float64)
        self._velocities_rad_s = np.zeros(description.joint_count)
        self._active_command = np.zeros(description.joint_count)
        self._pending: deque[tuple[float, FloatArray]] = deque()
        self.commands_received = 0
        self.stops_received = 0
        self.stop_hang_s = 0.0
        self._lock = threading.RLock()
        self._fault: str | None = None
        self._frozen: JointFeedback | None = None
        self._fail_next: dict[str, str] = {}
        # The limits the quick path holds joints to, with its margin (infinite ones stay infinite).
        self._checked_limits_rad = list(
            zip(
                (description.lower_limits_rad + LIMIT_CHECK_MARGIN_RAD).tolist(),
                (description.upper_limits_rad - LIMIT_CHECK_MARGIN_RAD).tolist(),
                strict=True,
            )
        )
        self._joint_count = description.joint_count

    # Fault injection ------------------------------------------------------------------------
    def inject_fault(self, fault: str | None) -> None:
        """The arm reports ``fault`` in its feedback (None: cleared) and, like the firmware, stops."""
        with self._lock:
            self._fault = fault
            if fault is not None:
                self._halt()

    def freeze_feedback(self, frozen: bool) -> None:
        """The feedback stops updating (a stalled cyclic channel): the same old reading comes back."""
        with self._lock:
            self._frozen = None
            if frozen:
                self._frozen = JointFeedback(
                    self._positions_rad.copy(), self._velocities_rad_s.copy(), self._t_s, self._fault
                )

    def fail_next(self, operation: str, message: str = "connection lost") -> None:
        """The next ``read`` or ``send`` raises :class:`AdapterOperationError` with ``message``."""
        if operation not in ("read", "send"):
            raise ValueError(f"operation must be read or send, not {operation!r}")
        with self._lock:
            self._fail_next[operation] = message

    def _raise_if_failing(self, operation: str) -> None:
        message = self._fail_next.pop(operation, None)
        if message is not None:
            raise AdapterOperationError("fake", f"{operation}: {message}")

    # The robot adapter protocol ---------------------------------------------------------------
    def open(self) -> None:
        return None

    def close(self) -> None:
        self.stop()

    def read_feedback(self, now_s: float) -> JointFeedback:
        with self._lock:
            self._raise_if_failing("read")
            self._advance(now_s)
            if self._frozen is not None:
                return self._frozen
            positions, velocities = self._positions_rad.copy(), self._velocities_rad_s.copy()
            return JointFeedback(positions, velocities, now_s, self._fault)

    def send_joint_velocities(self, velocities_rad_s: FloatArray, now_s: float) -> None:
        command = np.asarray(velocities_rad_s, dtype=np.float64)
        problem = None
        if command.shape != (self._joint_count,):
            problem = f"expected {self._joint_count} joint velocities, got {command.shape}"
        elif not np.isfinite(command).all():
            problem = f"non-finite joint velocities {command.tolist()}"
        if problem is not None:
            # As the Kortex adapter does: nothing of it reaches the joints, and the arm stops.
            with self._lock:
                self._advance(now_s)
                self._halt()
            raise AdapterOperationError("fake", f"{problem}: the arm was stopped instead")
        with self._lock:
            self._raise_if_failing("send")
            self._advance(now_s)
            if self._fault is None:  # a faulted arm ignores motion commands
                self._pending.append((now_s + self.latency_s, command.copy()))
            self.commands_received += 1

    def stop(self) -> None:
        """Zero the command at once (a stop is not delayed like a streamed command)."""
        if self.stop_hang_s > 0.0:
            threading.Event().wait(self.stop_hang_s)  # an RPC that does not come back in time
        with self._lock:
            if self._now_s is not None:
                self._advance(self._now_s())
            self._halt()
            self.stops_received += 1

    def _halt(self) -> None:
        self._pending.clear()
        self._active_command = np.zeros(self.description.joint_count)

    @property
    def active_command_rad_s(self) -> FloatArray:
        """The command the joints are following now [rad/s]."""
        with self._lock:
            return self._active_command.copy()

    def _advance(self, now_s: float) -> None:
        while self._t_s < now_s:
            if self._pending and self._pending[0][0] <= self._t_s:
                self._active_command = self._pending.popleft()[1]
                continue
            until_s = now_s if not self._pending else min(now_s, self._pending[0][0])
            self._integrate(until_s - self._t_s)
            self._t_s = until_s
        while self._pending and self._pending[0][0] <= self._t_s:
            self._active_command = self._pending.popleft()[1]

    def _integrate(self, duration_s: float) -> None:
        """Advance ``duration_s`` [s] under the active command, stopping joints exactly at their limits.

        A joint that would cross a limit inside the interval is integrated only up to the crossing
        (found by bisection on the closed form), then held at the limit with zero velocity for as
        long as the command pushes into it; so the result does not depend on how often it is polled.
        """
        if duration_s > 0.0 and self._integrate_clear_of_limits(duration_s):
            return
        lower, upper = self.description.lower_limits_rad, self.description.upper_limits_rad
        remaining_s = duration_s
        for _ in range(2 * self._joint_count + 1):
            if remaining_s <= 0.0:
                return
            command = self._active_command.copy()
            # A joint resting on a limit while the command pushes into it stays there.
            pinned = ((self._positions_rad >= upper) & (command > 0.0)) | (
                (self._positions_rad <= lower) & (command < 0.0)
            )
            command[pinned] = 0.0
            self._velocities_rad_s[pinned] = 0.0
            positions, velocities = self._response(command, remaining_s)
            if not self._leaves_limits_by(command, remaining_s, lower, upper):
                self._positions_rad, self._velocities_rad_s = positions, velocities
                return
            step_s = self._first_crossing_s(command, remaining_s, lower, upper)
            positions, velocities = self._response(command, step_s)
            at_limit = (positions >= upper - 1e-12) | (positions <= lower + 1e-12)
            positions = np.clip(positions, lower, upper)
            velocities[at_limit & ~pinned] = 0.0
            self._positions_rad, self._velocities_rad_s = positions, velocities
            remaining_s -= step_s
        self._positions_rad = np.clip(self._positions_rad, lower, upper)

    def _integrate_clear_of_limits(self, duration_s: float) -> bool:
        """:meth:`_integrate` where no joint can reach a limit (the usual case), else False (and
        nothing done). The same closed form as :meth:`_response`, term for term, on the joints' floats
        (a 7-vector costs numpy more in calls than in arithmetic).

        The velocity moves monotonically from its present value to the command, so no joint travels
        farther than ``max(|v|, |v_cmd|) * duration_s``: within that of no limit, none is pinned and
        none crosses one.
        """
        positions = self._positions_rad.tolist()
        velocities = self._velocities_rad_s.tolist()
        commands = self._active_command.tolist()
        for position, v0, command, (lower, upper) in zip(
            positions, velocities, commands, self._checked_limits_rad, strict=True
        ):
            reach = max(abs(v0), abs(command)) * duration_s
            if not (lower < position - reach and position + reach < upper):
                return False
        lag_s = self.lag_s
        if lag_s <= 0.0:
            self._positions_rad = np.array(
                [p + c * duration_s for p, c in zip(positions, commands, strict=True)]
            )
            self._velocities_rad_s = np.array(commands)
            return True
        decay = math.exp(-duration_s / lag_s)
        rise = 1.0 - decay
        self._positions_rad = np.array(
            [
                p + (c * duration_s + (v0 - c) * lag_s * rise)
                for p, v0, c in zip(positions, velocities, commands, strict=True)
            ]
        )
        self._velocities_rad_s = np.array(
            [c + (v0 - c) * decay for v0, c in zip(velocities, commands, strict=True)]
        )
        return True

    def _response(self, command: FloatArray, duration_s: float) -> tuple[FloatArray, FloatArray]:
        """Closed-form first-order response after ``duration_s`` [s]: positions [rad], velocities [rad/s]."""
        v0 = self._velocities_rad_s
        if self.lag_s <= 0.0:
            return self._positions_rad + command * duration_s, command.copy()
        decay = math.exp(-duration_s / self.lag_s)
        velocities = command + (v0 - command) * decay
        travel = command * duration_s + (v0 - command) * self.lag_s * (1.0 - decay)
        return self._positions_rad + travel, velocities

    def _first_crossing_s(
        self, command: FloatArray, horizon_s: float, lower: FloatArray, upper: FloatArray
    ) -> float:
        """Earliest time in (0, horizon_s] at which some joint reaches a limit (bisection, 1 us)."""
        low_s, high_s = 0.0, horizon_s
        while high_s - low_s > 1e-6:
            middle_s = 0.5 * (low_s + high_s)
            if self._leaves_limits_by(command, middle_s, lower, upper):
                high_s = middle_s
            else:
                low_s = middle_s
        return high_s

    def _leaves_limits_by(
        self, command: FloatArray, horizon_s: float, lower: FloatArray, upper: FloatArray
    ) -> bool:
        """Whether some joint is outside its limits at any time in (0, horizon_s].

        A first-order response has at most one turning point (where the velocity crosses zero), so
        checking the end and that point covers the whole interval.
        """
        times = [horizon_s]
        if self.lag_s > 0.0:
            v0 = self._velocities_rad_s
            # A zero or tiny command has no turning point: the division's inf/nan are filtered below.
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                ratio = (v0 - command) / (-command)
                turning_s = np.where(
                    ratio > 1.0, self.lag_s * np.log(np.where(ratio > 1.0, ratio, 1.0)), np.inf
                )
            times.extend(float(t) for t in turning_s if 0.0 < t < horizon_s)
        for t_s in times:
            positions, _ = self._response(command, t_s)
            if np.any((positions > upper) | (positions < lower)):
                return True
        return False


def create(config: FakeRobotConfig, context: AdapterContext) -> FakeRobot:
    """Registry factory for ``robot.adapter.kind: fake``."""
    if context.robot is None:
        raise AdapterInitError("fake", "the fake robot needs the robot model description")
    return FakeRobot(
        context.robot, config.lag_s, config.latency_s, start_time_s=context.now_s(), now_s=context.now_s
    )
