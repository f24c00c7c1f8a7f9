"""One control step, with no timing inside: inputs -> virtual link -> servo -> robot, then the state.

:meth:`ControlPipeline.step` is what the fixed-rate loop calls every tick and what tests and replay
call directly with their own times. Data flow of a tick:

1. read every input once (``daemon.fusion``: one snapshot, freshness applied);
2. read the arm's joints and compute the effector pose and Jacobian (``daemon.servo.robot_model``);
3. advance the virtual link (``daemon.link``: the paper's Eqs. 2-6);
4. resolved-rate servo to the desired pose, limited (``daemon.servo.resolved_rate``);
5. send the joint velocities to the robot adapter;
6. update the trial and hand the state message to every display (Zenoh, the simulated operator).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from adapters.base import RobotAdapter
from daemon.config.models import Config
from daemon.fusion.input_frame import InputFrame, InputReader
from daemon.geometry.rotations import Mat3
from daemon.link.virtual_link import ControlMode, LinkOutput, VirtualLink
from daemon.servo.resolved_rate import ServoLimits, resolved_rate
from daemon.servo.robot_model import RobotModel
from daemon.task.trial import TargetResult, Trial
from protocol.state import PoseMessage, StateMessage, TargetMessage

Display = Callable[[StateMessage], None]


def _vec(values: np.ndarray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


class ControlPipeline:
    """The daemon's per-tick computation.

    Args:
        config: the validated configuration.
        model: the arm's kinematic model.
        inputs: the input seam (live sources or a recording).
        robot: the robot adapter that receives the joint velocities.
        make_trial: builds the trial around the effector position at t0 [m], or None for free
            teleoperation.
    """

    def __init__(
        self,
        config: Config,
        model: RobotModel,
        inputs: InputReader,
        robot: RobotAdapter,
        make_trial: Callable[[np.ndarray], Trial] | None,
    ) -> None:
        self.config = config
        self.model = model
        self.inputs = inputs
        self.robot = robot
        self._make_trial = make_trial
        self.trial: Trial | None = None
        self.displays: list[Display] = []
        self.on_target_reached: list[Callable[[TargetResult], None]] = []
        control = config.control
        self._limits = ServoLimits(
            joint_speed_rad_s=np.minimum(model.velocity_limits_rad_s, control.joint_speed_limit_rad_s),
            linear_speed_m_s=control.cartesian_speed_limit_m_s,
            angular_speed_rad_s=control.angular_speed_limit_rad_s,
            lower_limits_rad=model.lower_limits_rad,
            upper_limits_rad=model.upper_limits_rad,
            joint_limit_margin_rad=control.joint_limit_margin_rad,
        )
        self._mode: ControlMode = control.mode
        self._link: VirtualLink | None = None
        self._desired_rotation_in_world: Mat3 | None = None
        self._last_t_s: float | None = None
        self._pending_mode: ControlMode | None = None
        self._pending_reattach = False
        self.tick = 0
        self.last_state: StateMessage | None = None

    @property
    def mode(self) -> ControlMode:
        return self._mode

    def request_mode(self, mode: ControlMode) -> None:
        """Switch mode at the next tick (the link re-anchors, the desired point does not jump)."""
        self._pending_mode = mode

    def request_reattach(self) -> None:
        """Re-shape the link at the next tick (a new t0), without moving the desired point."""
        self._pending_reattach = True

    def step(self, now_s: float) -> StateMessage:
        """Run one control tick at daemon time ``now_s`` [s] and return the state message."""
        dt_s = (
            0.0
            if self._last_t_s is None
            else min(max(now_s - self._last_t_s, 0.0), self.config.loop.max_dt_s)
        )
        self._last_t_s = now_s
        frame = self.inputs.read(now_s)
        feedback = self.robot.read_feedback(now_s)
        effector_pose, jacobian = self.model.effector_pose_and_jacobian(feedback.positions_rad)

        if self._link is None or self._desired_rotation_in_world is None:
            # t0: the desired pose starts at the effector, orientation held from here on (Eq. 2).
            self._link = VirtualLink(self._mode, effector_pose.position)
            self._desired_rotation_in_world = effector_pose.rotation.copy()
            if self._make_trial is not None:
                self.trial = self._make_trial(effector_pose.position.copy())
        link = self._link
        if self._pending_mode is not None:
            self._mode = self._pending_mode
            link.set_mode(self._pending_mode)
            self._pending_mode = None
        if self._pending_reattach:
            link.reattach()
            self._pending_reattach = False

        link_output = link.step(frame.body_pose_in_world, frame.joystick_velocity_in_world, dt_s)
        servo = resolved_rate(
            effector_pose,
            jacobian,
            link_output.desired_position_in_world,
            self._desired_rotation_in_world,
            self.config.control.gain_per_s,
            self.config.control.damping,
            self._limits,
            feedback.positions_rad,
        )
        reasons = list(frame.reasons)
        command = servo.joint_velocities_rad_s
        if not np.all(np.isfinite(command)):
            # Never hand a non-finite value to a robot adapter.
            command = np.zeros(self.model.joint_count)
            reasons.append("servo_non_finite")
        elif servo.scale < 1.0:
            reasons.append("speed_limited")
        self.robot.send_joint_velocities(command, now_s)

        target = self._update_trial(now_s, effector_pose.position)
        status = "holding" if link_output.holding else "tracking"
        state = self._state_message(
            now_s,
            status,
            tuple(reasons),
            frame,
            link_output,
            effector_pose.position,
            feedback.positions_rad,
            command,
            target,
        )
        self.tick += 1
        self.last_state = state
        for display in self.displays:
            display(state)
        return state

    def _update_trial(self, now_s: float, effector_position: np.ndarray) -> TargetMessage | None:
        if self.trial is None:
            return None
        reached = self.trial.update(now_s, effector_position)
        if reached is not None:
            for callback in self.on_target_reached:
                callback(reached)
        index, position = self.trial.current_index, self.trial.current_target
        if index is None or position is None:
            return None
        return TargetMessage.model_construct(
            index=index, position_in_world=_vec(position), radius=self.trial.tolerance_m
        )

    def _state_message(
        self,
        now_s: float,
        status: str,
        reasons: tuple[str, ...],
        frame: InputFrame,
        link_output: LinkOutput,
        effector_position: np.ndarray,
        joint_positions: np.ndarray,
        command: np.ndarray,
        target: TargetMessage | None,
    ) -> StateMessage:
        body_sample = frame.body_sample
        body = None
        if body_sample is not None:
            q = body_sample.quat_xyzw
            body = PoseMessage.model_construct(
                position=_vec(body_sample.position_in_world),
                quat_xyzw=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            )
        # model_construct: every field is built here from checked numbers; validation would only cost time.
        return StateMessage.model_construct(
            schema_version=1,
            t=now_s,
            seq=self.tick,
            mode=self._mode,
            status=status,
            reasons=reasons,
            body_pose_in_world=body,
            link_in_body=_vec(link_output.link_in_body),
            joystick_velocity_in_world=_vec(link_output.joystick_velocity_in_world),
            desired_position_in_world=_vec(link_output.desired_position_in_world),
            effector_position_in_world=_vec(effector_position),
            joint_positions=tuple(float(v) for v in joint_positions),
            joint_velocity_command=tuple(float(v) for v in command),
            target=target,
        )
