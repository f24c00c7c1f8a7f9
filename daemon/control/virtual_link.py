"""The virtual link between the body frame E_H and the desired effector point E*, in five modes.

:class:`VirtualLink` keeps the little state the paper's equations need (the desired point and the
link vector) and applies :mod:`daemon.control.equations` once per control step. It also owns the
re-anchoring rule: whenever the link is (re)attached, by an explicit re-attach, a mode switch or the
return of a lost body pose, it is reshaped at that instant from the *current desired point*, so the
desired point never jumps.

With an amplification (``control.amplification``, fitted to the user's range of motion by
``bodylink range-calibrate``) the body's motion since t0 is scaled before the paper's equations see
it (:func:`daemon.control.equations.amplified_body_pose`): body and dual mode carry the link by the
amplified pose, mixed mode takes its body axes from it, and bubble mode measures the zone on the
body's own turn and amplifies the excess past it. t0 is the last (re)attach, so re-anchoring never
jumps either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.rotations import RigidPose, Vec3
from common.vocabulary import ControlMode
from daemon.control.equations import (
    amplified_body_pose,
    body_tip_position,
    bubble_link_step,
    bubble_position,
    bubble_rotation,
    dual_link_step,
    joystick_step,
    mixed_point,
    on_joystick_axes,
    shape_link,
)

# ``mixed`` mode's default: depth (the body frame's X at t0) from the joystick, the rest from the body.
DEPTH_FROM_JOYSTICK = (False, True, True)


@dataclass(frozen=True, slots=True)
class ModeParameters:
    """What the modes beyond the paper's are configured with (``control.mixing``, ``control.bubble``).

    Attributes:
        from_body: ``mixed`` mode's axes (the body frame's X, Y, Z at t0): True where the body moves
            the point, False where the joystick does.
        bubble_zone_rad: ``bubble`` mode's neutral zone, the body's turn since t0 [rad].
        bubble_rate_per_s: ``bubble`` mode's rate past the zone [1/s].
        bubble_zone_m: ``bubble`` mode's neutral zone, the body's displacement since t0 [m].
        rotation_gain: the body's rotation since t0 is scaled by it (1: the paper's modes, bit for bit).
        translation_gain: the body's translation since t0 is scaled by it (1: the paper's).
        pivot_in_body: the point the body turns about, in its frame [m] (the amplified turn swings the
            link about it; its translation is the one scaled); zero: the body frame's origin.
    """

    from_body: tuple[bool, bool, bool] = DEPTH_FROM_JOYSTICK
    bubble_zone_rad: float = float(np.deg2rad(10.0))
    bubble_rate_per_s: float = 2.0
    bubble_zone_m: float = 0.03
    rotation_gain: float = 1.0
    translation_gain: float = 1.0
    pivot_in_body: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class LinkOutput:
    """The result of one step.

    Attributes:
        desired_position_in_world: x_{W -> E*}(t) [m].
        link_in_body: x_{E_H -> E*}(t) [m] (in joystick and mixed mode: the vector the display draws
            from the body to the desired point; it plays no part in the control law there; with an
            amplification: the link the amplified pose carries, ``x* = R_a l + p_a``).
        joystick_velocity_in_world: the joystick velocity actually applied this step [m/s] (zero
            when the mode ignores the joystick or the link is holding).
        holding: True when the mode needs a body pose and has none: the desired point stays put.
    """

    desired_position_in_world: Vec3
    link_in_body: Vec3
    joystick_velocity_in_world: Vec3
    holding: bool
    bubble: BubbleState | None = None


@dataclass(frozen=True, slots=True)
class BubbleState:
    """Where the body is with respect to bubble mode's neutral zone (around its pose at t0).

    Attributes:
        turn_rad: the body's turn since t0 [rad].
        displacement_m: the body's displacement since t0 [m].
        zone_rad, zone_m: the zone (``control.bubble``) [rad, m].
        past_zone: either is past the zone: the excess drives the tip at the rate.
    """

    turn_rad: float
    displacement_m: float
    zone_rad: float
    zone_m: float
    past_zone: bool


class VirtualLink:
    """Desired effector point from the body pose and the joystick (paper Eqs. 2-6, per-axis mixing, bubble,
    amplification).

    Args:
        mode: the initial mode.
        start_position_in_world: x_{W -> E_R}(t0), the effector position at start [m].
        parameters: the mixed and bubble modes' own (None: the defaults).
    """

    def __init__(
        self,
        mode: ControlMode,
        start_position_in_world: Vec3,
        parameters: ModeParameters | None = None,
    ) -> None:
        self._mode: ControlMode = mode
        self._parameters = parameters or ModeParameters()
        self._pivot_in_body = np.array(self._parameters.pivot_in_body, dtype=np.float64)
        self._desired_position_in_world = np.array(start_position_in_world, dtype=np.float64)
        self._link_in_body = np.zeros(3)
        self._anchored = False
        # The body's pose at t0: mixed mode's axes, the bubble's centre.
        self._start_rotation_in_world = np.eye(3)
        self._start_body_position_in_world = np.zeros(3)
        # Mixed mode's t0: the point and the rigid link; the joystick's travel since, and this step's part.
        self._start_point_in_world = self._desired_position_in_world.copy()
        self._start_link_in_body = np.zeros(3)
        self._joystick_travel_in_world = np.zeros(3)
        self._joystick_increment_in_world = np.zeros(3)
        # Bubble mode: the body's pose held to the zone, and where the body was in it at the last step.
        self._held_rotation_in_world = np.eye(3)
        self._held_position_in_world = np.zeros(3)
        # The pose that carried the link at the last step (the body's own without an amplification).
        self._carried_rotation_in_world = np.eye(3)
        self._carried_position_in_world = np.zeros(3)
        self.bubble: BubbleState | None = None

    @property
    def mode(self) -> ControlMode:
        return self._mode

    @property
    def desired_position_in_world(self) -> Vec3:
        return self._desired_position_in_world.copy()

    @property
    def link_in_body(self) -> Vec3:
        return self._link_in_body.copy()

    def limit_desired(self, desired_position_in_world: Vec3, body_pose_in_world: RigidPose | None) -> None:
        """The safety layer clamped the desired point (workspace, keep-out): make it the link's own,
        so that the joystick's integration does not wind up beyond the boundary.

        In body mode (and in bubble mode inside the zone) the point is a pure function of the body pose
        and is not written back: when the body turns back, the point comes back inside by itself. In
        mixed mode only this tick's push of the joystick into the boundary is taken back, on the
        joystick's axes: the body's share of the clamp is never absorbed into the joystick's travel.
        """
        if self._mode == "body" or (self._mode == "bubble" and not (self.bubble and self.bubble.past_zone)):
            return
        if self._mode == "mixed":
            if self._anchored:
                self._take_back_joystick_push(desired_position_in_world - self._desired_position_in_world)
            self._desired_position_in_world = np.array(desired_position_in_world, dtype=np.float64)
            if body_pose_in_world is not None:
                self._link_in_body = shape_link(
                    body_pose_in_world.rotation, body_pose_in_world.position, self._desired_position_in_world
                )
            return
        self._desired_position_in_world = np.array(desired_position_in_world, dtype=np.float64)
        if self._mode in ("dual", "bubble") and body_pose_in_world is not None and self._anchored:
            # The bubble's rate grows the link as the joystick does in dual mode: reshaped the same way,
            # from the pose that carries the link (held to the zone; amplified).
            if self._mode == "bubble":
                rotation, position = self._held_rotation_in_world, self._held_position_in_world
            else:
                rotation, position = self._carried_rotation_in_world, self._carried_position_in_world
            self._link_in_body = shape_link(rotation, position, self._desired_position_in_world)

    def _take_back_joystick_push(self, correction_in_world: Vec3) -> None:
        """Mixed mode: undo the part of this tick's joystick increment that pushed against the clamp's
        correction [m, in W] (no more than the correction), with the least change of the travel on the
        joystick's axes."""
        size = float(np.linalg.norm(correction_in_world))
        if size == 0.0:
            return
        normal = correction_in_world / size
        pushed = max(float(normal @ self._joystick_increment_in_world), -size)
        along_axes = on_joystick_axes(self._start_rotation_in_world, normal, self._parameters.from_body)
        reach = float(along_axes @ along_axes)  # |P_J n|^2: how much the joystick's axes can do along n
        if pushed < 0.0 and reach > 1e-12:
            self._joystick_travel_in_world = self._joystick_travel_in_world - along_axes * (pushed / reach)

    def reattach(self) -> None:
        """Reshape the link at the next step (new t0), keeping the desired point where it is."""
        self._anchored = False

    def set_mode(self, mode: ControlMode) -> None:
        """Switch mode; the link is re-anchored so the desired point does not jump."""
        if mode != self._mode:
            self._mode = mode
            self.reattach()

    def step(
        self, body_pose_in_world: RigidPose | None, joystick_velocity_in_world: Vec3, dt_s: float
    ) -> LinkOutput:
        """Advance by one control step of ``dt_s`` [s].

        Args:
            body_pose_in_world: T_{W -> E_H}(t), or None when no fresh body pose is available.
            joystick_velocity_in_world: the joystick velocity in W for this step [m/s].
            dt_s: the step [s].
        """
        zero = np.zeros(3)
        if self._mode == "joystick":
            self._desired_position_in_world = joystick_step(
                self._desired_position_in_world, joystick_velocity_in_world, dt_s
            )
            if body_pose_in_world is not None:
                self._link_in_body = shape_link(
                    body_pose_in_world.rotation, body_pose_in_world.position, self._desired_position_in_world
                )
            # Leaving joystick mode must re-anchor from wherever the joystick took the point.
            self._anchored = False
            return self._output(joystick_velocity_in_world, holding=False)

        if body_pose_in_world is None:
            # No body pose: hold the desired point, and re-anchor when the body comes back.
            self._anchored = False
            return self._output(zero, holding=True)

        rotation, position = body_pose_in_world.rotation, body_pose_in_world.position
        if self._mode == "mixed":
            return self._mixed_step(rotation, position, joystick_velocity_in_world, dt_s)
        if not self._anchored:
            self._link_in_body = shape_link(rotation, position, self._desired_position_in_world)
            self._start_rotation_in_world = np.array(rotation, dtype=np.float64)
            self._start_body_position_in_world = np.array(position, dtype=np.float64)
            self._anchored = True
        applied = zero
        if self._mode == "bubble":
            return self._bubble_step(rotation, position, dt_s)
        rotation, position = self._amplified(rotation, position)
        self._carried_rotation_in_world, self._carried_position_in_world = rotation, position
        if self._mode == "dual":
            self._link_in_body = dual_link_step(
                self._link_in_body, rotation, joystick_velocity_in_world, dt_s
            )
            applied = np.asarray(joystick_velocity_in_world, dtype=np.float64)
        self._desired_position_in_world = body_tip_position(rotation, position, self._link_in_body)
        return self._output(applied, holding=False)

    def _amplified(self, rotation: np.ndarray, position: Vec3) -> tuple[np.ndarray, Vec3]:
        """The pose that carries the link: the body's, its motion since t0 amplified."""
        parameters = self._parameters
        return amplified_body_pose(
            self._start_rotation_in_world,
            self._start_body_position_in_world,
            rotation,
            position,
            parameters.rotation_gain,
            parameters.translation_gain,
            self._pivot_in_body,
        )

    def _bubble_step(self, rotation: np.ndarray, position: Vec3, dt_s: float) -> LinkOutput:
        parameters = self._parameters
        held, turn_rad = bubble_rotation(self._start_rotation_in_world, rotation, parameters.bubble_zone_rad)
        held_position, displacement_m = bubble_position(
            self._start_body_position_in_world, position, parameters.bubble_zone_m
        )
        # The zone is the body's own; the amplification scales the posture and its excess past the zone.
        held, held_position = self._amplified(held, held_position)
        rotation, position = self._amplified(rotation, position)
        self._held_rotation_in_world, self._held_position_in_world = held, held_position
        past_zone = turn_rad > parameters.bubble_zone_rad or displacement_m > parameters.bubble_zone_m
        self.bubble = BubbleState(
            turn_rad, displacement_m, parameters.bubble_zone_rad, parameters.bubble_zone_m, past_zone
        )
        if past_zone:
            self._link_in_body = bubble_link_step(
                self._link_in_body,
                rotation,
                position,
                held,
                held_position,
                parameters.bubble_rate_per_s,
                dt_s,
            )
        self._desired_position_in_world = body_tip_position(held, held_position, self._link_in_body)
        return self._output(np.zeros(3), holding=False)

    def _mixed_step(
        self, rotation: np.ndarray, position: Vec3, joystick_velocity_in_world: Vec3, dt_s: float
    ) -> LinkOutput:
        if not self._anchored:  # t0: the body's axes now, the link to the desired point, no travel yet
            self._start_point_in_world = self._desired_position_in_world.copy()
            self._start_rotation_in_world = np.array(rotation, dtype=np.float64)
            self._start_body_position_in_world = np.array(position, dtype=np.float64)
            self._start_link_in_body = shape_link(rotation, position, self._desired_position_in_world)
            self._joystick_travel_in_world = np.zeros(3)
            self._joystick_increment_in_world = np.zeros(3)
            self._anchored = True
        from_body = self._parameters.from_body
        self._joystick_travel_in_world = joystick_step(
            self._joystick_travel_in_world, joystick_velocity_in_world, dt_s
        )
        velocity = np.asarray(joystick_velocity_in_world, dtype=np.float64)
        applied = on_joystick_axes(self._start_rotation_in_world, velocity, from_body)
        self._joystick_increment_in_world = (
            applied * dt_s
        )  # what of this step moves the point: the clamp's rule
        body_tip = body_tip_position(*self._amplified(rotation, position), self._start_link_in_body)
        self._desired_position_in_world = mixed_point(
            self._start_point_in_world,
            self._start_rotation_in_world,
            body_tip,
            self._joystick_travel_in_world,
            from_body,
        )
        # What the display draws: the body to the desired point, in the body frame (x_H->E*).
        self._link_in_body = shape_link(rotation, position, self._desired_position_in_world)
        return self._output(applied, holding=False)

    def _output(self, applied_velocity: Vec3, holding: bool) -> LinkOutput:
        return LinkOutput(
            desired_position_in_world=self._desired_position_in_world.copy(),
            link_in_body=self._link_in_body.copy(),
            joystick_velocity_in_world=np.array(applied_velocity, dtype=np.float64),
            holding=holding,
            bubble=self.bubble if self._mode == "bubble" and not holding else None,
        )
