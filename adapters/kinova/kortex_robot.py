"""The Kinova Gen3 as a :class:`~adapters.base.RobotAdapter`, driven with joint speeds over Kortex.

What Kortex demands and this adapter guarantees:

- units: the daemon speaks rad and rad/s, Kortex deg and deg/s (positions in 0..360);
- a joint speed command holds until replaced or ``Stop()`` (its ``duration`` is not implemented),
  so every exit path (``close()``, an exception or a cancellation inside ``with robot:``, garbage
  collection, interpreter exit) sends zero speeds for all joints and then ``Stop()``;
- the robot processes high-level commands every 25 ms: at most ``command_rate_hz`` (40) commands
  per second go out whatever the loop rate; the newest command is the one sent at the next allowed
  instant, on the daemon clock passed as ``now_s``, and nothing is ever queued; a command that
  missed its instant by a whole interval (a stall, a frozen process) is dropped, never sent late;
- a non-finite (or wrongly sized) command never reaches the robot: zero speeds and ``Stop()`` go
  out instead, the adapter latches a fault and raises :class:`InvalidCommandError`;
- the arm's fault state (ArmState IN_FAULT, base and actuator fault banks of the cyclic feedback)
  is reported in ``JointFeedback.fault`` on every reading; ``open()`` reads the state before any
  other call and refuses an arm in fault (it gets ``Stop()`` alone: it refuses speed commands);
- the robot's own ``connection_inactivity_timeout`` never sees a stalled control loop (Kortex's
  ``SessionManager`` keeps the session alive from its own thread): the daemon's loop watchdog
  calls ``stop()`` for that; the arm's timeout covers a frozen process or a dropped link.

Threads: the control loop calls ``read_feedback``/``send_joint_velocities``; a watchdog thread may
call ``stop()`` at any time. Robot calls are serialised (each is bounded by ``rpc_timeout_ms``) and
a command overtaken by a stop is dropped, so a late command cannot restart the arm after a stop.
"""

from __future__ import annotations

import logging
import threading
import weakref
from dataclasses import replace
from typing import Any, Generic, TypeVar

import numpy as np

from adapters.base import (
    AdapterError,
    AdapterInitError,
    AdapterOperationError,
    JointFeedback,
)
from adapters.kinova.config import KortexRobotConfig
from adapters.kinova.kortex_session import (
    ADAPTER,
    ARM_IN_FAULT,
    ARMSTATE_IN_FAULT,
    KortexModules,
    KortexSession,
    error_text,
    feedback_faults,
    load_kortex_modules,
)
from adapters.registry import AdapterContext
from common.arrays import FloatArray

_log = logging.getLogger(__name__)


class InvalidCommandError(AdapterOperationError):
    """A command was non-finite or had the wrong size: the arm was stopped instead."""


def wrap_angles_rad(angles_rad: FloatArray, centers_rad: FloatArray) -> FloatArray:
    """Each angle's representative in ``(center - pi, center + pi]`` [rad]."""
    return np.asarray(centers_rad + np.pi - np.mod(np.pi - (angles_rad - centers_rad), 2.0 * np.pi))


T = TypeVar("T")


class CommandThrottle(Generic[T]):
    """Latest-value-wins throttle: at most one send per ``min_interval_s`` on the caller's clock.

    ``submit`` replaces the pending item (never queues); ``take_due`` hands it out when the
    interval since the last send has passed. An item is good only around its instant: one still
    pending ``min_interval_s`` after it fell due is dropped (counted in ``expired``), since no one
    asked for it then (the loop stalled, or the whole process froze and the arm has stopped by
    itself meanwhile): sending it late would restart the arm on a command from before the gap.
    """

    def __init__(self, min_interval_s: float) -> None:
        self.min_interval_s = min_interval_s
        self._pending: T | None = None
        self._submitted_s = 0.0
        self._last_send_s: float | None = None
        self.expired = 0

    def submit(self, item: T, now_s: float) -> None:
        self._pending = item
        self._submitted_s = now_s

    def take_due(self, now_s: float) -> T | None:
        if self._pending is None:
            return None
        if self._last_send_s is not None and now_s - self._last_send_s < self.min_interval_s:
            return None
        due_s = self._submitted_s
        if self._last_send_s is not None:
            due_s = max(due_s, self._last_send_s + self.min_interval_s)
        if now_s - due_s > self.min_interval_s:
            self._pending = None
            self.expired += 1
            return None
        item, self._pending = self._pending, None
        self._last_send_s = now_s
        return item

    def mark_sent(self, now_s: float) -> None:
        """Count a send made outside the throttle (a stop) against the rate."""
        self._last_send_s = now_s

    def clear(self) -> None:
        self._pending = None


class KortexRobot:
    """A Kinova Gen3 (6 or 7 DOF) over Kortex.

    Args:
        config: the ``kind: kortex`` settings.
        context: the daemon clock (feedback stamps, stop timing) and the robot model.
        modules: the Kortex classes; None resolves ``kortex_api`` on ``open()``.
    """

    def __init__(
        self, config: KortexRobotConfig, context: AdapterContext, modules: KortexModules | None = None
    ) -> None:
        self.config = config
        self._context = context
        self._modules = modules
        self._joint_count = config.joint_count
        self._wrap_centers_rad = _wrap_centers(config, context)
        self._session: KortexSession | None = None
        self._finalizer: weakref.finalize[[], KortexRobot] | None = None
        self._state_lock = threading.Lock()  # throttle, stop epoch, latched faults
        self._io_lock = threading.Lock()  # one robot call at a time
        # (command [rad/s], stop epoch when submitted)
        self._throttle: CommandThrottle[tuple[FloatArray, int]] = CommandThrottle(
            config.min_command_interval_s
        )
        self._stop_epoch = 0
        self._latched_faults: list[str] = []
        self._last_feedback: JointFeedback | None = None
        self._last_robot_faults: list[str] = []
        self.commands_sent = 0
        self.feedback_errors = 0

    # -- lifecycle ---------------------------------------------------------------------------------

    def open(self) -> None:
        """Connect, open the sessions, read the arm state, select single-level servoing and stop
        any leftover motion.

        An arm in fault refuses speed commands: it gets ``Stop()`` alone, the sessions are closed
        and opening fails with "arm in fault: clear it in Kinova's Web App".

        Raises:
            AdapterUnavailable: ``kortex_api`` is missing.
            AdapterInitError: the robot cannot be reached, is in fault or does not match the config.
        """
        if self._session is not None and not self._session.closed:
            return
        session = KortexSession(self._modules or load_kortex_modules(), self.config)
        try:
            session.connect()
            # The state first: every call after this one is one an arm in fault may refuse.
            if session.arm_state() == ARMSTATE_IN_FAULT:
                # Stop() alone, then the sessions closed (the close below is then a no-op).
                failures = session.close(zero_speeds=False)
                also = "".join(f"; {failure}" for failure in failures)
                raise AdapterInitError(ADAPTER, f"{ARM_IN_FAULT}, then start again{also}")
            joint_count = len(session.measured_joint_angles_deg())
            if joint_count != self._joint_count:
                raise AdapterInitError(
                    ADAPTER,
                    f"the robot has {joint_count} joints, robot.adapter.joint_count is {self._joint_count}",
                )
            session.set_single_level_servoing()
            # A previous client may have died mid-motion, and its last speed still holds.
            failures = session.stop_motion()
            if failures:
                raise AdapterInitError(ADAPTER, f"cannot stop the arm: {'; '.join(failures)}")
        except Exception as error:
            session.close()
            if isinstance(error, AdapterError):
                raise
            where = self.config.ip_address
            raise AdapterInitError(
                ADAPTER, f"cannot open the robot at {where}: {error_text(error)}"
            ) from error
        except BaseException:  # cancelled or interrupted half-way: release what was opened
            session.close()
            raise
        with self._state_lock:
            self._throttle.clear()
            self._latched_faults.clear()
        self._last_feedback = None
        self._session = session
        # Last line of defence: a robot object dropped or left open at interpreter exit still stops
        # the arm. The callback holds the session, not the adapter, so it cannot keep it alive.
        self._finalizer = weakref.finalize(self, session.close)

    def close(self) -> None:
        """Zero speeds + ``Stop()``, close the sessions, disconnect. Best-effort, bounded, idempotent."""
        finalizer, self._finalizer = self._finalizer, None
        if finalizer is None:
            return
        with self._state_lock:
            self._stop_epoch += 1
            self._throttle.clear()
        acquired = self._io_lock.acquire(timeout=self._lock_wait_s())
        try:
            finalizer()
        finally:
            if acquired:
                self._io_lock.release()

    def __enter__(self) -> KortexRobot:
        self.open()
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    # -- RobotAdapter ------------------------------------------------------------------------------

    def send_joint_velocities(self, velocities_rad_s: FloatArray, now_s: float) -> None:
        """Command joint velocities [rad/s], joint_1 first; sent at most ``command_rate_hz``.

        Raises:
            InvalidCommandError: non-finite or wrongly sized (zero speeds + ``Stop()`` were sent).
            AdapterOperationError: the robot refused the command or did not answer.
        """
        session = self._require_open()
        command = np.asarray(velocities_rad_s, dtype=np.float64)
        if command.shape != (self._joint_count,) or not np.all(np.isfinite(command)):
            reason = f"invalid joint velocity command {np.array2string(command, precision=4)}"
            with self._state_lock:
                self._latched_faults.append(reason)
            failures = self._stop_now(session)
            also = "".join(f"; {failure}" for failure in failures)
            raise InvalidCommandError(ADAPTER, f"{reason}: zero speeds and Stop() sent instead{also}")
        with self._state_lock:
            self._throttle.submit((command.copy(), self._stop_epoch), now_s)
        self._send_if_due(session, now_s)

    def read_feedback(self, now_s: float) -> JointFeedback:
        """Joint positions [rad] and velocities [rad/s] from the cyclic feedback, with the fault state.

        The reading is stamped with the daemon clock on receipt. Also sends the pending command if
        its instant (on ``now_s``) has come. A failed or malformed reading is counted in
        ``feedback_errors`` and the previous reading (with its own, older stamp) is returned, so the
        daemon's staleness check sees the gap.

        Raises:
            AdapterOperationError: no reading has succeeded yet, or a pending command failed.
        """
        session = self._require_open()
        self._send_if_due(session, now_s)
        router_errors = session.take_router_errors()
        if router_errors:
            with self._state_lock:
                self._latched_faults.extend(f"router error: {error}" for error in router_errors)
        with self._io_lock:
            try:
                feedback = session.refresh_feedback()
            except Exception as error:
                return self._previous_feedback(f"RefreshFeedback failed: {error_text(error)}")
        receive_time_s = self._context.now_s()
        try:
            parsed = self._parse_feedback(feedback, receive_time_s)
        except (ValueError, TypeError, AttributeError, IndexError) as error:
            return self._previous_feedback(f"malformed feedback: {error}")
        self._last_feedback = parsed
        return parsed

    def stop(self) -> None:
        """Zero speeds for all joints, then ``Stop()``, now (not rate limited). Any thread, any time.

        Raises:
            AdapterOperationError: a stop call failed (the other one was still attempted).
        """
        session = self._session
        if session is None or session.closed:
            return
        failures = self._stop_now(session)
        if failures:
            raise AdapterOperationError(ADAPTER, "; ".join(failures))

    # -- extras ------------------------------------------------------------------------------------

    def acknowledge_fault(self) -> None:
        """Forget the adapter's own latched faults (invalid command, router error).

        The robot's faults are not touched: clearing those is the operator's act on the robot.
        """
        with self._state_lock:
            self._latched_faults.clear()

    @property
    def commands_expired(self) -> int:
        """Commands dropped unsent because they missed their instant by a whole command interval."""
        return self._throttle.expired

    # -- internals ---------------------------------------------------------------------------------

    def _require_open(self) -> KortexSession:
        session = self._session
        if session is None or session.closed:
            raise AdapterOperationError(ADAPTER, "the robot is not open")
        return session

    def _lock_wait_s(self) -> float:
        # An in-flight call ends within its router timeout; a stop waits that long, then goes anyway.
        return 2.0 * self.config.rpc_timeout_ms / 1000.0

    def _stop_now(self, session: KortexSession) -> list[str]:
        with self._state_lock:
            self._stop_epoch += 1
            self._throttle.clear()
        acquired = self._io_lock.acquire(timeout=self._lock_wait_s())
        try:
            failures = session.stop_motion()
        finally:
            if acquired:
                self._io_lock.release()
        with self._state_lock:
            self._throttle.mark_sent(self._context.now_s())
        return failures

    def _send_if_due(self, session: KortexSession, now_s: float) -> None:
        with self._state_lock:
            due = self._throttle.take_due(now_s)
        if due is None:
            return
        command_rad_s, epoch = due
        speeds_deg_s = np.degrees(command_rad_s).tolist()
        with self._io_lock:
            if epoch != self._stop_epoch:
                return  # a stop came after this command was submitted: it must not restart the arm
            try:
                session.send_joint_speeds(speeds_deg_s)
            except Exception as error:
                raise AdapterOperationError(
                    ADAPTER, f"SendJointSpeedsCommand failed: {error_text(error)}"
                ) from error
        self.commands_sent += 1

    def _previous_feedback(self, reason: str) -> JointFeedback:
        self.feedback_errors += 1
        _log.debug("kortex: %s", reason)
        if self._last_feedback is None:
            raise AdapterOperationError(ADAPTER, f"no feedback from the robot yet ({reason})")
        return replace(self._last_feedback, fault=self._fault_text(self._last_robot_faults))

    def _parse_feedback(self, feedback: Any, receive_time_s: float) -> JointFeedback:
        actuators = feedback.actuators
        if len(actuators) < self._joint_count:
            raise ValueError(f"{len(actuators)} actuators in the feedback, expected {self._joint_count}")
        positions_deg = np.array([float(actuators[i].position) for i in range(self._joint_count)])
        velocities_deg_s = np.array([float(actuators[i].velocity) for i in range(self._joint_count)])
        if not (np.all(np.isfinite(positions_deg)) and np.all(np.isfinite(velocities_deg_s))):
            raise ValueError("non-finite joint position or velocity")
        robot_faults = feedback_faults(feedback, self._joint_count)
        self._last_robot_faults = robot_faults
        return JointFeedback(
            positions_rad=wrap_angles_rad(np.radians(positions_deg), self._wrap_centers_rad),
            velocities_rad_s=np.radians(velocities_deg_s),
            receive_time_s=receive_time_s,
            fault=self._fault_text(robot_faults),
        )

    def _fault_text(self, robot_faults: list[str]) -> str | None:
        with self._state_lock:
            faults = robot_faults + self._latched_faults
        return "; ".join(faults) if faults else None


def _wrap_centers(config: KortexRobotConfig, context: AdapterContext) -> FloatArray:
    """Centre of each joint's angle window [rad].

    Kortex reports every joint in 0..360 deg. The model wants continuous joints in (-pi, pi]
    (centre 0) and revolute joints inside their limits: centring the window on the middle of the
    limits gives the one representative that can lie inside them (on the Gen3 that is (-pi, pi]
    too, all its limits being within +-pi). Without a model, every joint gets (-pi, pi].
    """
    robot = context.robot
    if robot is None or robot.joint_count != config.joint_count:
        return np.zeros(config.joint_count)
    lower, upper = np.asarray(robot.lower_limits_rad), np.asarray(robot.upper_limits_rad)
    bounded = np.isfinite(lower) & np.isfinite(upper)
    return np.where(bounded, 0.5 * (np.where(bounded, lower, 0.0) + np.where(bounded, upper, 0.0)), 0.0)


def create(config: KortexRobotConfig, context: AdapterContext) -> KortexRobot:
    """Registry factory for ``robot.adapter.kind: kortex``.

    Raises:
        AdapterUnavailable: ``kortex_api`` is not installed (the message says how to get it).
        AdapterInitError: the robot model does not fit a Kortex arm with this joint count.
    """
    robot = context.robot
    if robot is not None and robot.name.startswith("jaco"):
        raise AdapterInitError(ADAPTER, f"robot.model {robot.name} is not a Kortex arm (Gen3 only)")
    if robot is not None and robot.joint_count != config.joint_count:
        raise AdapterInitError(
            ADAPTER,
            f"robot.model {robot.name} has {robot.joint_count} joints, joint_count is {config.joint_count}",
        )
    return KortexRobot(config, context, load_kortex_modules())
