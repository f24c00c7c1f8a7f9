"""The control law of one armed tick: virtual link -> allowed desired point -> resolved-rate servo.

:class:`LinkController` owns what the paper's method keeps between ticks (the virtual link, the
desired orientation held since t0) and runs it only while the daemon is armed; the pipeline around
it decides when that is and limits whatever it asks for (``daemon.limit``).

- :meth:`anchor` is t0 (Eq. 2): at every arm the desired pose starts at the effector, so arming
  never makes the arm lurch toward an old point;
- :meth:`step` advances the link (Eqs. 3-6), clamps the desired point into the workspace box and out
  of the keep-out boxes (written back into the link, so the joystick does not wind up beyond the
  boundary), and servos the effector toward it: by the damped pseudo-inverse (``control.solver: dls``)
  or by the QP servo (``qp``: joint limits and keep-out boxes, fixed in W or attached to the tracked
  body at the frame's body pose, for several arm points as constraints; a failed solve, or body boxes
  with no body pose seen since the arm, is a zero command, its reason appended and kept in
  :attr:`LinkController.failure` for the pipeline to stop on);
- :meth:`held_output` is what the display shows while not armed.

The desired orientation is held from t0 (Eq. 2) unless ``control.orientation.source`` turns it
(``daemon.control.orientation``): by the joystick's angular velocity (integrated each armed tick) or
by the body's rotation since t0; either way it never leads the effector's by more than
``control.orientation.lead_limit_deg``. Every re-anchoring (arm, reattach, mode switch) re-bases the
body's t0 at the desired orientation of that moment, so the orientation never jumps.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from common.reasons import LimitReason, clamped_target
from common.rotations import Mat3, RigidPose
from common.vocabulary import ControlMode, OrientationSource
from daemon.config.models import Config
from daemon.control.allowed_space import AllowedSpace
from daemon.control.keep_out_view import KeepOutView
from daemon.control.orientation import (
    OrientationView,
    body_orientation,
    joystick_orientation_step,
    limit_lead,
)
from daemon.control.qp_servo import Failed, QpServo
from daemon.control.resolved_rate import ServoLimits, resolved_rate
from daemon.control.robot_model import RobotModel
from daemon.control.virtual_link import LinkOutput, ModeParameters, VirtualLink
from daemon.sense.input_frame import InputFrame


class LinkController:
    """The virtual link and the servo, between arms.

    Args:
        config: the validated configuration (control gains and caps).
        servo_limits: the caps of the servo (joint and Cartesian speeds, joint limits).
        allowed_space: where the desired point may be (workspace minus keep-out boxes, in W).
        model: the arm's kinematics, which the QP servo needs (``control.solver: qp``) for its arm points.

    Raises:
        ValueError: the QP servo without a model, or an arm point's frame that is not in the model.
    """

    def __init__(
        self,
        config: Config,
        servo_limits: ServoLimits,
        allowed_space: AllowedSpace,
        model: RobotModel | None = None,
    ) -> None:
        control = config.control
        self._gain_per_s = control.gain_per_s
        self._damping = control.damping
        self._allowed_space = allowed_space
        self._servo_limits = servo_limits
        self.mode: ControlMode = control.mode
        bubble = control.bubble
        amplification = control.amplification
        self._mode_parameters = ModeParameters(
            control.mixing.from_body,
            bubble.zone_rad,
            bubble.rate_per_s,
            bubble.zone_m,
            amplification.rotation_gain,
            amplification.translation_gain,
            amplification.pivot_in_body_m,
        )
        self._link: VirtualLink | None = None
        self._desired_rotation_in_world: Mat3 | None = None
        orientation = control.orientation
        self._orientation_source: OrientationSource = orientation.source
        self._body_gain = orientation.body_gain
        self._lead_limit_rad = orientation.lead_limit_rad
        # Body source: R_E(t0) and R_body(t0), re-based at every re-anchoring (R_body(t0) at the first
        # body pose after it).
        self._orientation_t0_in_world: Mat3 | None = None
        self._body_rotation_t0_in_world: Mat3 | None = None
        self._angular_velocity_in_world = np.zeros(3)
        self._lead_limited = False
        self._qp: QpServo | None = None
        if control.solver == "qp":
            if model is None:
                raise ValueError("control.solver = 'qp': the QP servo needs the robot model")
            self._qp = QpServo.from_config(config, model, servo_limits, allowed_space.keep_out)
        self._last_raw_rad_s: np.ndarray | None = None
        self.failure: str | None = None  # the QP servo's failure of the last step, None when it solved

    def anchor(self, effector_pose_in_world: RigidPose) -> None:
        """t0: the desired pose starts at the effector, orientation held from here on (Eq. 2)."""
        self._link = VirtualLink(self.mode, effector_pose_in_world.position, self._mode_parameters)
        self._desired_rotation_in_world = effector_pose_in_world.rotation.copy()
        self._rebase_orientation()
        self._last_raw_rad_s = None
        if self._qp is not None:
            self._qp.reset()  # the warm start belongs to the motion before

    def set_mode(self, mode: ControlMode) -> None:
        """Switch mode; the link re-anchors at the desired point (no jump)."""
        self.mode = mode
        if self._link is not None:
            self._link.set_mode(mode)
        self._rebase_orientation()

    def reattach(self) -> None:
        """Re-shape the link at the next step (a new t0), keeping the desired point."""
        if self._link is not None:
            self._link.reattach()
        self._rebase_orientation()

    def _rebase_orientation(self) -> None:
        """A new t0 for the body source: the desired orientation now, the body's at its next pose."""
        self._orientation_t0_in_world = self._desired_rotation_in_world
        self._body_rotation_t0_in_world = None

    def _turn_orientation(
        self, frame: InputFrame, effector_rotation_in_world: Mat3, rotation: Mat3, dt_s: float
    ) -> Mat3:
        """This tick's desired orientation by the configured source (``held``: ``rotation`` itself)."""
        source = self._orientation_source
        self._lead_limited = False
        if source == "held":
            return rotation
        if source == "joystick":
            omega = frame.joystick_angular_velocity_in_world
            self._angular_velocity_in_world = omega
            turned = joystick_orientation_step(rotation, omega, dt_s)
        else:
            body = frame.body_pose_in_world
            t0 = self._orientation_t0_in_world
            if body is None or t0 is None:
                return rotation  # no body pose this tick: held where it is
            if self._body_rotation_t0_in_world is None:
                self._body_rotation_t0_in_world = body.rotation.copy()
            turned = body_orientation(t0, self._body_rotation_t0_in_world, body.rotation, self._body_gain)
        turned, self._lead_limited = limit_lead(turned, effector_rotation_in_world, self._lead_limit_rad)
        self._desired_rotation_in_world = turned
        return turned

    def step(
        self,
        frame: InputFrame,
        effector_pose_in_world: RigidPose,
        jacobian: np.ndarray,
        joint_positions_rad: np.ndarray,
        dt_s: float,
        reasons: list[str],
        previous_command_rad_s: np.ndarray | None = None,
    ) -> tuple[LinkOutput, np.ndarray]:
        """One armed tick: the link's output and the servo's raw joint velocities [rad/s].

        Reasons that act (``link_holding``, ``target_workspace:z_max``, ``speed_limited``, a QP
        failure such as ``qp_infeasible``) are appended to ``reasons``. ``previous_command_rad_s`` is
        the command sent last tick (the QP's acceleration window is around it); None: the servo's own
        last output (zero after an arm).
        """
        link, rotation = self._link, self._desired_rotation_in_world
        if link is None or rotation is None:
            raise RuntimeError("LinkController.step before anchor(): arm first")
        rotation = self._turn_orientation(frame, effector_pose_in_world.rotation, rotation, dt_s)
        link_output = link.step(frame.body_pose_in_world, frame.joystick_velocity_in_world, dt_s)
        if link_output.holding:
            reasons.append(LimitReason.LINK_HOLDING)
        desired, clamp_reasons = self._allowed_space.clamp(link_output.desired_position_in_world)
        if clamp_reasons:
            reasons.extend(clamped_target(reason) for reason in clamp_reasons)
            link.limit_desired(desired, frame.body_pose_in_world)
            # The link as the clamp left it (reshaped in dual mode), the rest of the step's output kept.
            link_output = replace(
                link_output, desired_position_in_world=desired, link_in_body=link.link_in_body
            )
        self.failure = None
        if self._qp is not None:
            previous = previous_command_rad_s
            if previous is None:
                previous = (
                    self._last_raw_rad_s
                    if self._last_raw_rad_s is not None
                    else np.zeros_like(joint_positions_rad)
                )
            result = self._qp.step(
                effector_pose_in_world,
                jacobian,
                link_output.desired_position_in_world,
                rotation,
                joint_positions_rad,
                previous,
                dt_s,
                frame.body_pose_in_world,  # places the body boxes (control.qp.body_boxes)
            )
            if isinstance(result, Failed):
                # Never a stale command: zero, and the reason the pipeline stops on.
                self.failure = result.reason
                reasons.append(result.reason)
                raw = np.zeros_like(joint_positions_rad)
            else:
                if result.scale < 1.0:
                    reasons.append(LimitReason.SPEED_LIMITED)
                raw = result.joint_velocities_rad_s
            self._last_raw_rad_s = raw
            return link_output, raw
        servo = resolved_rate(
            effector_pose_in_world,
            jacobian,
            link_output.desired_position_in_world,
            rotation,
            self._gain_per_s,
            self._damping,
            self._servo_limits,
            joint_positions_rad,
        )
        if servo.scale < 1.0:
            reasons.append(LimitReason.SPEED_LIMITED)
        return link_output, servo.joint_velocities_rad_s

    def keep_out_view(
        self, joint_positions_rad: np.ndarray, body_pose_in_world: RigidPose | None
    ) -> KeepOutView | None:
        """What the QP servo keeps apart, for the state (None with the pseudo-inverse)."""
        if self._qp is None:
            return None
        return self._qp.keep_out_view(joint_positions_rad, body_pose_in_world)

    def orientation_view(self) -> OrientationView | None:
        """What turns the desired orientation, for the state; None when it is held (the default)."""
        rotation = self._desired_rotation_in_world
        if self._orientation_source == "held" or rotation is None:
            return None
        return OrientationView(
            self._orientation_source, rotation, self._angular_velocity_in_world, self._lead_limited
        )

    def held_output(self, effector_position_in_world: np.ndarray, stopping: bool) -> LinkOutput:
        """Not armed. While stopping, the desired point shown is where the link was left; once
        stopped, it is the effector, where the next arm anchors the link (Eq. 2): no jump then."""
        zero = np.zeros(3)
        self._angular_velocity_in_world = zero  # not armed: the joystick turns nothing
        self._lead_limited = False
        link = self._link
        if link is None or not stopping:
            link_in_body = zero if link is None else link.link_in_body
            return LinkOutput(effector_position_in_world.copy(), link_in_body, zero, holding=True)
        return LinkOutput(link.desired_position_in_world, link.link_in_body, zero, holding=True)
