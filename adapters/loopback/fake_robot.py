"""The loopback arm: integrates the commanded joint velocities, like a real velocity-controlled arm.

It is not a perfect follower, so that the servo is tested against something realistic:

- ``latency_s``: a command takes effect this long after it was sent (transport + the robot's own
  command cycle);
- ``lag_s``: the joint velocity loop is first order, ``dv/dt = (v_cmd - v) / lag``;
- revolute joints stop at their position limits, as the firmware would stop them;
- like a Kinova Gen3, the last command stays in force until replaced or stopped.

Time is pulled, not pushed: every call passes the daemon clock and the arm integrates exactly (the
first-order response has a closed form over each interval of constant command) up to that instant,
so the result does not depend on how often it is asked.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from adapters.base import AdapterInitError, FloatArray, JointFeedback, RobotDescription
from adapters.registry import AdapterContext
from daemon.config.models import FakeRobotConfig


class FakeRobot:
    """A simulated joint-velocity-controlled arm.

    Args:
        description: joint count, limits and start pose of the arm.
        lag_s: time constant of the joint velocity response [s] (0: instantaneous).
        latency_s: delay from command to effect [s].
        start_time_s: daemon time at which the arm starts, at rest [s].
    """

    def __init__(
        self, description: RobotDescription, lag_s: float, latency_s: float, start_time_s: float = 0.0
    ) -> None:
        self.description = description
        self.lag_s = lag_s
        self.latency_s = latency_s
        self._t_s = start_time_s
        self._positions_rad = np.array(description.start_joint_positions_rad, dtype=np.float64)
        self._velocities_rad_s = np.zeros(description.joint_count)
        self._active_command = np.zeros(description.joint_count)
        self._pending: deque[tuple[float, FloatArray]] = deque()
        self.commands_received = 0
        self.stops_received = 0

    def open(self) -> None:
        return None

    def close(self) -> None:
        self.stop()

    def read_feedback(self, now_s: float) -> JointFeedback:
        self._advance(now_s)
        return JointFeedback(self._positions_rad.copy(), self._velocities_rad_s.copy(), now_s)

    def send_joint_velocities(self, velocities_rad_s: FloatArray, now_s: float) -> None:
        command = np.asarray(velocities_rad_s, dtype=np.float64)
        if command.shape != (self.description.joint_count,):
            raise ValueError(f"expected {self.description.joint_count} joint velocities, got {command.shape}")
        self._advance(now_s)
        self._pending.append((now_s + self.latency_s, command.copy()))
        self.commands_received += 1

    def stop(self) -> None:
        """Zero the command at once (a stop is not delayed like a streamed command)."""
        self._pending.clear()
        self._active_command = np.zeros(self.description.joint_count)
        self.stops_received += 1

    @property
    def active_command_rad_s(self) -> FloatArray:
        """The command the joints are following now [rad/s]."""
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
        command, v0 = self._active_command, self._velocities_rad_s
        if self.lag_s <= 0.0:
            velocities = command.copy()
            travel = command * duration_s
        else:
            decay = math.exp(-duration_s / self.lag_s)
            velocities = command + (v0 - command) * decay
            travel = command * duration_s + (v0 - command) * self.lag_s * (1.0 - decay)
        positions = self._positions_rad + travel
        clipped = np.clip(positions, self.description.lower_limits_rad, self.description.upper_limits_rad)
        at_limit = clipped != positions
        velocities[at_limit] = 0.0
        self._positions_rad = clipped
        self._velocities_rad_s = velocities


def create(config: FakeRobotConfig, context: AdapterContext) -> FakeRobot:
    """Registry factory for ``robot.adapter.kind: fake``."""
    if context.robot is None:
        raise AdapterInitError("fake", "the fake robot needs the robot model description")
    return FakeRobot(context.robot, config.lag_s, config.latency_s, start_time_s=context.now_s())
