"""A simulated participant who watches the AR display and reaches targets like the paper's subjects.

What it sees is what a headset wearer sees: the state messages the daemon publishes (desired point,
link, target), with a visuomotor delay. What it does:

- after a new target appears, it waits a reaction time (drawn from a range, seeded);
- **body mode**: turns and leans the thorax so the displayed tip goes to the target, preferring
  rotations to stepping (depth along the link needs a lean or a step);
- **joystick mode**: pushes the joystick toward the target, fully when far, less when close, and
  lets go inside the deadband;
- **dual mode**: a fast body rotation first, then joystick corrections (mostly depth) while the body
  keeps adjusting, as the paper observed;
- **mixed mode** (per-axis mixing, ``control.mixing``, which it has been told): both at once, each on
  its own axes of its body frame (its stance's: forward, left, up): the body turns for the body's
  axes, the hand pushes for the joystick's, and the body never steps (the mode is for people who
  cannot lean forward);
- **bubble mode** (``control.bubble``, which it has been told): as in body mode inside the zone; for a
  far target it turns or leans past the zone's border just as far as makes the tip travel at the
  speed it wants (the rate times the lead it computes from its own posture, the link it sees and its
  posture when the link was attached), never asking for more than :data:`BUBBLE_TIP_SPEED_M_S`, and
  comes back to the border as the tip nears the target;
- **with an amplification** (``control.amplification``, which it has been told, as a person learns the
  gain within the familiarisation): it plans with its body's effect on the tip scaled as the daemon
  scales it, the swing about the configured pivot in its tip Jacobian times the rotation gain and the
  pivot's own displacement times the translation gain (at its real posture: an approximation that the
  closed loop corrects), and in bubble mode computes the lead from its amplified postures;
- always sways a little while standing;
- asks to arm the daemon shortly after the session starts (``arm_after_s``), through the same
  command queue as a button or the command line, and again every 0.5 s until armed once; after a
  stop it never re-arms by itself (re-arming is a person's explicit act);
- in a study session (:meth:`SimulatedOperator.join_session`, then every session message through
  :meth:`SimulatedOperator.observe_session`) it is told when to arm, as the experimenter would tell
  a participant: ``arm_after_s`` after the familiarisation or a trial begins, and again after any
  stop within them. In the familiarisation it reaches for practice points near where it started,
  presses ``gain`` through every gain of the list and on to its choice (seeded), then ``keep``s it;
- its traits (:class:`~apps.participant.traits.ParticipantTraits`, the defaults unless a campaign
  installs others) set how much of a dual-mode reach it does with the body before the joystick, and
  how it learns from one trial of a mode to the next (the trial's rank in its name, "Body 2").

Speeds are bounded, movements are smoothed (first order), and the whole run is deterministic for a
seed. The operator's own dynamics advance on a fixed 5 ms step, independent of the loop rate: at each
step it perceives, decides and moves (a 200 Hz human model). The per-step arithmetic is on plain
floats (3- and 4-vectors, the 3 x 3 solve in closed form), where numpy's per-call overhead would
cost more than the arithmetic; the loopback daemon evaluates it every tick.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from adapters.base import JoystickSample, PoseSample
from adapters.joystick_mapping import JoystickMappingConfig, axes_matrix
from adapters.loopback.config import SimulatedOperatorConfig
from apps.participant.thorax import Floats3, Floats4, Stance, Sway, ThoraxKinematics
from apps.participant.traits import DEFAULT_TRAITS, ParticipantTraits, trial_rank
from daemon.config.models import AmplificationConfig, BubbleConfig, MixingConfig
from protocol.session import SessionMessage
from protocol.state import StateMessage

STEP_S = 0.005
SMOOTHING_S = 0.12  # time constant of the trunk's and hand's motor response [s]
SMOOTHING_ALPHA = 1.0 - math.exp(-STEP_S / SMOOTHING_S)  # the first-order response over one step
SETTLED_RATE = 0.05  # posture rate under which the body is "settled" [rad/s]
DLS_DAMPING = 1e-4  # added to the body's least-squares Gram matrix: bounded rates near singular postures
ARM_RETRY_S = 0.5  # how often the participant asks again while the daemon refuses to arm [s]
PRACTICE_REACH_M = 0.06  # familiarisation: practice points within this of where the arm started [m]
PRACTICE_POINT_S = 2.0  # ... a new one this often [s]
SESSION_STREAM = 9  # the session choices' own random stream: the reaching draws stay as outside sessions
BUBBLE_TIP_SPEED_M_S = 0.15  # bubble mode: the fastest it asks the tip to travel (what the arm follows)
_NO_RATE: Floats4 = (0.0, 0.0, 0.0, 0.0)
_NO_DEFLECTION: Floats3 = (0.0, 0.0, 0.0)


def _clip(value: float, bound: float) -> float:
    """``value`` within ``[-bound, bound]``."""
    return -bound if value < -bound else bound if value > bound else value


@dataclass(frozen=True, slots=True)
class SessionPlan:
    """What the simulated participant does in a session's familiarisation.

    Attributes:
        familiarisation_s: how long it practises before keeping a gain [s].
        gain_index: the gain it keeps (index into the session's gains); None: a seeded choice.
    """

    familiarisation_s: float = 20.0
    gain_index: int | None = None


@dataclass(slots=True)
class _Practice:
    """The familiarisation under way: where it started, the gain presses planned and done."""

    started_s: float
    center: np.ndarray
    choice: int
    presses_needed: int
    interval_s: float
    next_action_s: float
    point: Floats3
    point_count: int = 0
    point_until_s: float = 0.0
    presses: int = 0
    kept: bool = False


class SimulatedOperator:
    """The participant of the loopback backend.

    Args:
        config: behaviour parameters (``simulated_operator`` section).
        joystick_mapping: the daemon's joystick mapping, which the participant has learned.
        submit_command: the daemon's command queue entry (``submit(name, argument, origin)``);
            None: the participant never arms.
        traits: the dual-mode preference and the learning across trials (defaults: neither).
        mixing: ``control.mixing``, the axes of mixed mode (the daemon's; None: its defaults).
        bubble: ``control.bubble``, the zone and rate of bubble mode (the daemon's; None: its defaults).
        amplification: ``control.amplification``, the gains on its motion (the daemon's; None: 1 and 1).
    """

    def __init__(
        self,
        config: SimulatedOperatorConfig,
        joystick_mapping: JoystickMappingConfig,
        submit_command: Callable[..., object] | None = None,
        traits: ParticipantTraits = DEFAULT_TRAITS,
        mixing: MixingConfig | None = None,
        bubble: BubbleConfig | None = None,
        amplification: AmplificationConfig | None = None,
    ) -> None:
        self.config = config
        gains = amplification or AmplificationConfig()
        self._rotation_gain, self._translation_gain = gains.rotation_gain, gains.translation_gain
        self._pivot: Floats3 = gains.pivot_in_body_m
        self.traits = traits
        self._bubble = bubble or BubbleConfig()
        # Its marker's pose (sway included) when the daemon attached the link: the bubble's centre.
        self._bubble_centre: tuple[Floats3, Floats4] | None = None
        self._last_seen: tuple[str, str] | None = None  # (status, mode) of the last state
        self._from_body = (mixing or MixingConfig()).from_body
        self._body_axes: tuple[Floats3, Floats3, Floats3] | None = None  # the stance's, once it stands
        # What the traits make of the trial under way (its rank in its mode); all 1.0 by default,
        # and a product by 1.0 is exact: the default participant is the same bit for bit.
        self._reaction_scale = 1.0
        self._body_gain_scale = 1.0
        self._body_share = 1.0
        self._dual_goal: Floats3 | None = None
        self._submit_command = submit_command
        self._next_arm_request_s: float | None = None
        self._has_been_armed = False
        self._rng = np.random.default_rng(config.seed)
        self._sway = Sway(self._rng, config.sway_rad, config.sway_m)
        # The learned mapping, from world axes back to the device's: rows of its transpose.
        world_to_device = axes_matrix(joystick_mapping.axes_in_world).T
        self._world_to_device: tuple[Floats3, Floats3, Floats3] = tuple(  # type: ignore[assignment]
            (float(row[0]), float(row[1]), float(row[2])) for row in world_to_device
        )
        self._stance: Stance | None = None
        self._thorax: ThoraxKinematics | None = None
        self._posture: Floats4 = (0.0, 0.0, 0.0, 0.0)  # yaw, pitch, roll [rad], step [m]
        self._posture_rate: Floats4 = (0.0, 0.0, 0.0, 0.0)  # [rad/s, m/s]
        self._pinned = (False, False, False)  # yaw, pitch, roll held at the edge of the range last step
        self._deflection: Floats3 = (0.0, 0.0, 0.0)
        self._t_s: float | None = None
        self._seen: deque[StateMessage] = deque(maxlen=2048)
        self._target_index: int | None = None
        self._react_at_s = np.inf
        self._settled_since_s: float | None = None
        self._plan: SessionPlan | None = None
        self._session: SessionMessage | None = None
        self._session_rng = np.random.default_rng([config.seed, SESSION_STREAM])
        self._practice: _Practice | None = None

    # A study session -------------------------------------------------------------------------
    def join_session(self, plan: SessionPlan) -> None:
        """Take part in a study session (the familiarisation's plan); session messages follow."""
        self._plan = plan

    def observe_session(self, message: SessionMessage) -> None:
        """Receive one session message (what the headset and the experimenter say)."""
        before, self._session = self._session, message
        entered = before is None or (before.phase, before.trial_index, before.attempt) != (
            message.phase,
            message.trial_index,
            message.attempt,
        )
        if entered:
            self._practice = None
            rank = trial_rank(message.trial_name) if message.phase == "trial" else 1
            self._reaction_scale = self.traits.reaction_scale(rank)
            self._body_gain_scale = self.traits.body_gain_scale(rank)
            self._body_share = self.traits.body_share(rank)
            delay_s = self.config.arm_after_s
            active = message.phase in ("familiarisation", "trial")
            self._next_arm_request_s = message.t + delay_s if active and delay_s is not None else None

    # What the participant sees -------------------------------------------------------------
    def observe(self, state: StateMessage) -> None:
        """Receive one published state (the AR display)."""
        if self._stance is None:
            # The participant takes position in front of the effector when the session starts.
            effector = np.array(state.effector_position_in_world)
            marker = effector + np.array(self.config.thorax_offset_from_effector_m)
            self._stance = Stance.facing(marker, effector)
            self._thorax = ThoraxKinematics(self._stance)
            rotation = self._stance.neutral_marker_in_world.rotation
            self._body_axes = tuple(_floats3(rotation[:, k]) for k in range(3))  # type: ignore[assignment]
            self._t_s = state.t
        self._seen.append(state)
        seen = (state.status, state.mode)
        if state.status == "armed" and seen != self._last_seen and self._thorax is not None:
            # The daemon attached the link now.
            yaw, pitch, roll, step = self._posture
            sway_yaw, sway_pitch, sway_roll, sway_step = self._sway.values_at(state.t)
            self._bubble_centre = self._thorax.marker(
                yaw + sway_yaw, pitch + sway_pitch, roll + sway_roll, step + sway_step
            )
        self._last_seen = seen
        self._maybe_arm(state)

    def _maybe_arm(self, state: StateMessage) -> None:
        if self._session is not None and self._plan is not None:
            self._session_actions(state, self._session, self._plan)
            return
        if state.status == "armed":
            self._has_been_armed = True
        delay_s = self.config.arm_after_s
        if self._has_been_armed or delay_s is None or self._submit_command is None:
            return
        if self._next_arm_request_s is None:
            self._next_arm_request_s = state.t + delay_s
        if state.status == "disarmed" and state.t >= self._next_arm_request_s:
            self._submit_command("arm", None, "simulated_operator")
            self._next_arm_request_s = state.t + ARM_RETRY_S

    def _session_actions(self, state: StateMessage, session: SessionMessage, plan: SessionPlan) -> None:
        submit = self._submit_command
        if submit is None:
            return
        arm_at_s = self._next_arm_request_s
        if state.status == "disarmed" and arm_at_s is not None and state.t >= arm_at_s:
            submit("arm", None, "simulated_operator")
            self._next_arm_request_s = state.t + ARM_RETRY_S
        delay_s = self.config.arm_after_s
        if state.status == "armed" and session.phase in ("familiarisation", "trial") and delay_s is not None:
            # Told to arm again after any stop within the phase (a stop ends in disarmed).
            self._next_arm_request_s = state.t + delay_s
        if session.phase == "familiarisation" and state.status == "armed":
            self._familiarise(state, session, plan, submit)

    def _familiarise(
        self, state: StateMessage, session: SessionMessage, plan: SessionPlan, submit: Callable[..., object]
    ) -> None:
        practice = self._practice
        gains = session.gains_m_s
        if practice is None:
            count = len(gains)
            start = min(range(count), key=lambda index: abs(gains[index] - session.gain_m_s))
            choice = (
                int(self._session_rng.integers(count)) if plan.gain_index is None else plan.gain_index % count
            )
            # Tries every gain once (back to the first), then goes on to the one it prefers.
            needed = count + (choice - start) % count
            interval_s = plan.familiarisation_s / (needed + 1)
            center = np.array(state.effector_position_in_world)
            practice = self._practice = _Practice(
                state.t, center, choice, needed, interval_s, state.t + interval_s, _floats3(center)
            )
        if state.t >= practice.point_until_s:
            offset = self._session_rng.uniform(-1.0, 1.0, 3) * PRACTICE_REACH_M
            practice.point = _floats3(practice.center + offset)
            practice.point_count += 1
            practice.point_until_s = state.t + PRACTICE_POINT_S
        if practice.kept or state.t < practice.next_action_s:
            return
        practice.next_action_s = state.t + practice.interval_s
        if (
            practice.presses >= practice.presses_needed
            and abs(session.gain_m_s - gains[practice.choice]) < 1e-9
        ):
            submit("keep", None, "simulated_operator")
            practice.kept = True
            return
        submit("gain", None, "simulated_operator")
        practice.presses += 1

    def _aim(self, state: StateMessage) -> tuple[int, Floats3] | None:
        """The target index and position the participant reaches for: the shown target, or in a
        familiarisation its practice point (negative indices)."""
        if state.target is not None:
            return state.target.index, state.target.position_in_world
        practice = self._practice
        session = self._session
        if practice is not None and session is not None and session.phase == "familiarisation":
            return -practice.point_count, practice.point
        return None

    # What the devices report ---------------------------------------------------------------
    def body_pose(self, now_s: float) -> PoseSample | None:
        """Thorax marker pose at ``now_s``, or None before the participant has arrived."""
        self._advance(now_s)
        thorax = self._thorax
        if thorax is None:
            return None
        yaw, pitch, roll, step = self._posture
        sway_yaw, sway_pitch, sway_roll, sway_step = self._sway.values_at(now_s)
        position, quat_xyzw = thorax.marker(
            yaw + sway_yaw, pitch + sway_pitch, roll + sway_roll, step + sway_step
        )
        return PoseSample(np.array(position), np.array(quat_xyzw), receive_time_s=now_s)

    def joystick(self, now_s: float) -> JoystickSample:
        """Joystick deflection in device axes at ``now_s`` (zero while the hand rests)."""
        self._advance(now_s)
        x, y, z = self._deflection
        deflection = np.array((_clip(x, 1.0), _clip(y, 1.0), _clip(z, 1.0)))
        return JoystickSample(deflection, (False, False), receive_time_s=now_s)

    # Behaviour ---------------------------------------------------------------------------
    def _advance(self, now_s: float) -> None:
        if self._t_s is None:
            return
        while self._t_s + STEP_S <= now_s + 1e-12:
            self._t_s += STEP_S
            self._update(self._t_s)

    def _perceived(self, t_s: float) -> StateMessage | None:
        """The newest state the participant has had time to see at ``t_s``."""
        visible_before_s = t_s - self.config.visual_delay_s
        while len(self._seen) > 1 and self._seen[1].t <= visible_before_s:
            self._seen.popleft()
        first = self._seen[0] if self._seen else None
        return first if first is not None and first.t <= visible_before_s else None

    def _update(self, t_s: float) -> None:
        """One 5 ms step: perceive, decide, and move (first-order motor response, bounded posture)."""
        state = self._perceived(t_s)
        wanted_rate, wanted_deflection = _NO_RATE, _NO_DEFLECTION
        aim = None if state is None else self._aim(state)
        if state is not None and aim is not None:
            index, position = aim
            if index != self._target_index:
                self._target_index = index
                low, high = self.config.reaction_time_s
                self._react_at_s = t_s + float(self._rng.uniform(low, high)) * self._reaction_scale
                self._settled_since_s = None
                self._dual_goal = None
            if t_s >= self._react_at_s:
                desired = state.desired_position_in_world
                error = (position[0] - desired[0], position[1] - desired[1], position[2] - desired[2])
                wanted_rate, wanted_deflection = self._decide(state, error, t_s)
        # First-order motor response toward the wanted rates, then the posture within its bounds.
        alpha = SMOOTHING_ALPHA
        yaw_rate, pitch_rate, roll_rate, step_rate = self._posture_rate
        yaw_rate += alpha * (wanted_rate[0] - yaw_rate)
        pitch_rate += alpha * (wanted_rate[1] - pitch_rate)
        roll_rate += alpha * (wanted_rate[2] - roll_rate)
        step_rate += alpha * (wanted_rate[3] - step_rate)
        self._posture_rate = (yaw_rate, pitch_rate, roll_rate, step_rate)
        x, y, z = self._deflection
        self._deflection = (
            x + alpha * (wanted_deflection[0] - x),
            y + alpha * (wanted_deflection[1] - y),
            z + alpha * (wanted_deflection[2] - z),
        )
        yaw, pitch, roll, step = self._posture
        yaw_limit, pitch_limit, roll_limit = self.config.posture_limits_rad
        self._pinned = (
            abs(yaw + yaw_rate * STEP_S) > yaw_limit,
            abs(pitch + pitch_rate * STEP_S) > pitch_limit,
            abs(roll + roll_rate * STEP_S) > roll_limit,
        )
        self._posture = (
            _clip(yaw + yaw_rate * STEP_S, yaw_limit),
            _clip(pitch + pitch_rate * STEP_S, pitch_limit),
            _clip(roll + roll_rate * STEP_S, roll_limit),
            _clip(step + step_rate * STEP_S, self.config.body_step_range_m),
        )

    def _decide(self, state: StateMessage, error: Floats3, t_s: float) -> tuple[Floats4, Floats3]:
        """Posture rate [rad/s, m/s] and joystick deflection wanted for the perceived error [m]."""
        mode = state.mode
        rate, deflection = _NO_RATE, _NO_DEFLECTION
        body_error = hand_error = error
        if mode == "mixed":
            body_error, hand_error = self._split_by_axes(error)
        if mode in ("body", "dual", "mixed", "bubble") and self._thorax is not None:
            # Dual mode: the participants turned but did not step; the joystick did the depth.
            step_weight = 0.3 if mode in ("body", "bubble") else 0.0
            gain = self.config.body_gain_per_s * self._body_gain_scale
            gain *= 1.0 if self._settled_since_s is None else 0.5
            if mode == "dual" and self._body_share < 1.0:
                body_error = self._dual_body_error(state.desired_position_in_world, error)
            tip_velocity = (body_error[0] * gain, body_error[1] * gain, body_error[2] * gain)
            if mode == "bubble":
                tip_velocity = self._bubble_tip_velocity(self._thorax, state.link_in_body, tip_velocity, t_s)
            rate = self._body_rate(self._thorax, state.link_in_body, tip_velocity, step_weight)
            posture_rate = self._posture_rate
            # A trunk pinned at the edge of its range is not moving, whatever it tries (then, in dual
            # mode, the hand takes over, as a person with a small range of motion would).
            pinned = self._pinned
            moving = any(abs(posture_rate[k]) > SETTLED_RATE and not pinned[k] for k in range(3))
            if not moving and self._settled_since_s is None and t_s - self._react_at_s > 0.3:
                self._settled_since_s = t_s
        if mode in ("joystick", "mixed") or (mode == "dual" and self._settled_since_s is not None):
            full_m = self.config.joystick_full_deflection_error_m
            push = (
                _clip(hand_error[0] / full_m, 1.0),
                _clip(hand_error[1] / full_m, 1.0),
                _clip(hand_error[2] / full_m, 1.0),
            )
            deflection = tuple(  # type: ignore[assignment]
                _clip(a * push[0] + b * push[1] + c * push[2], 1.0) for a, b, c in self._world_to_device
            )
        return rate, deflection

    def _bubble_tip_velocity(
        self, thorax: ThoraxKinematics, link_in_body: Floats3, wanted: Floats3, t_s: float
    ) -> Floats3:
        """Bubble mode: the tip velocity [m/s] to ask of the posture, ``wanted`` (capped) less what the
        excess posture already drives, ``k (x_B - x_c)``: so it leans out as far as makes the tip go
        at the speed it wants, and back to the zone's border as the wanted speed falls."""
        speed = math.sqrt(wanted[0] ** 2 + wanted[1] ** 2 + wanted[2] ** 2)
        if speed > BUBBLE_TIP_SPEED_M_S:
            wanted = tuple(v * BUBBLE_TIP_SPEED_M_S / speed for v in wanted)  # type: ignore[assignment]
        centre = self._bubble_centre
        if centre is None:
            return wanted
        yaw, pitch, roll, step = self._posture
        sway_yaw, sway_pitch, sway_roll, sway_step = self._sway.values_at(t_s)
        position, quat = thorax.marker(yaw + sway_yaw, pitch + sway_pitch, roll + sway_roll, step + sway_step)
        position0, quat0 = centre
        held_quat = _quat_toward(quat0, quat, self._bubble.zone_rad)
        offset = (position[0] - position0[0], position[1] - position0[1], position[2] - position0[2])
        distance = math.sqrt(offset[0] ** 2 + offset[1] ** 2 + offset[2] ** 2)
        inside = 1.0 if distance <= self._bubble.zone_m else self._bubble.zone_m / distance
        held_position: Floats3 = tuple(p0 + o * inside for p0, o in zip(position0, offset, strict=True))  # type: ignore[assignment]
        if self._rotation_gain != 1.0 or self._translation_gain != 1.0:
            # The daemon's zone is on its own posture; the gains scale the posture and its excess.
            position, quat = self._amplified(centre, position, quat)
            held_position, held_quat = self._amplified(centre, held_position, held_quat)
        rigid_tip = _quat_rotate(quat, link_in_body)
        held_tip = _quat_rotate(held_quat, link_in_body)
        rate = self._bubble.rate_per_s
        lead = tuple(rigid_tip[k] + position[k] - held_tip[k] - held_position[k] for k in range(3))
        return wanted[0] - rate * lead[0], wanted[1] - rate * lead[1], wanted[2] - rate * lead[2]

    def _amplified(
        self, centre: tuple[Floats3, Floats4], position: Floats3, quat: Floats4
    ) -> tuple[Floats3, Floats4]:
        """A marker pose with its motion since the attach amplified as the daemon does it
        (:func:`daemon.control.equations.amplified_body_pose`, about the configured pivot)."""
        (position0, quat0), pivot = centre, self._pivot
        amplified = _quat_amplified(quat0, quat, self._rotation_gain)
        lever0, lever, lever_a = (_quat_rotate(q, pivot) for q in (quat0, quat, amplified))
        k_t = self._translation_gain
        moved = tuple(
            position0[k] + lever0[k] + k_t * (position[k] + lever[k] - position0[k] - lever0[k]) - lever_a[k]
            for k in range(3)
        )
        return moved, amplified  # type: ignore[return-value]

    def _split_by_axes(self, error: Floats3) -> tuple[Floats3, Floats3]:
        """Mixed mode: the error [m] on the body's axes and the rest, on the joystick's (in W)."""
        axes = self._body_axes
        if axes is None:
            return error, error
        body = [0.0, 0.0, 0.0]
        for axis, from_body in zip(axes, self._from_body, strict=True):
            if from_body:
                along = axis[0] * error[0] + axis[1] * error[1] + axis[2] * error[2]
                body[0] += along * axis[0]
                body[1] += along * axis[1]
                body[2] += along * axis[2]
        return (body[0], body[1], body[2]), (error[0] - body[0], error[1] - body[1], error[2] - body[2])

    def _dual_body_error(self, desired: Floats3, error: Floats3) -> Floats3:
        """The error [m] the body corrects in dual mode with a body share under 1: first toward the
        share of the reach (the goal fixed when it reacted), then the share of what is left."""
        share = self._body_share
        if self._settled_since_s is not None:
            return error[0] * share, error[1] * share, error[2] * share
        goal = self._dual_goal
        if goal is None:
            goal = desired[0] + share * error[0], desired[1] + share * error[1], desired[2] + share * error[2]
            self._dual_goal = goal
        return goal[0] - desired[0], goal[1] - desired[1], goal[2] - desired[2]

    def _body_rate(
        self, thorax: ThoraxKinematics, link_in_body: Floats3, tip_velocity: Floats3, step_weight: float
    ) -> Floats4:
        """Weighted damped least squares from a wanted tip velocity [m/s] to a posture rate, bounded.

        ``rate = W J^T (J W J^T + d I)^-1 v`` with ``W = diag(1, 1, 1, step_weight)``; the 3 x 3
        symmetric system is solved by its adjugate (positive definite: the damping ``d`` > 0).
        """
        yaw, pitch, roll, _ = self._posture
        rows = thorax.tip_jacobian(yaw, pitch, roll, link_in_body)
        if self._rotation_gain != 1.0 or self._translation_gain != 1.0:
            # The link's swing about the configured pivot c (J(l) - J(c)) times the rotation gain, the
            # pivot's own motion J(c) times the translation gain: how the daemon's amplification scales
            # what its posture does to the tip.
            k_r, k_t = self._rotation_gain, self._translation_gain
            marker_rows = thorax.tip_jacobian(yaw, pitch, roll, self._pivot)
            rows = tuple(  # type: ignore[assignment]
                tuple(k_r * (a - b) + k_t * b for a, b in zip(row, marker, strict=True))
                for row, marker in zip(rows, marker_rows, strict=True)
            )
        (j00, j01, j02, j03), (j10, j11, j12, j13), (j20, j21, j22, j23) = rows
        w, d = step_weight, DLS_DAMPING
        # The Gram matrix J W J^T + d I (symmetric: six entries).
        g00 = j00 * j00 + j01 * j01 + j02 * j02 + w * j03 * j03 + d
        g01 = j00 * j10 + j01 * j11 + j02 * j12 + w * j03 * j13
        g02 = j00 * j20 + j01 * j21 + j02 * j22 + w * j03 * j23
        g11 = j10 * j10 + j11 * j11 + j12 * j12 + w * j13 * j13 + d
        g12 = j10 * j20 + j11 * j21 + j12 * j22 + w * j13 * j23
        g22 = j20 * j20 + j21 * j21 + j22 * j22 + w * j23 * j23 + d
        # Its cofactors (the adjugate, symmetric too) and determinant: x = adj v / det.
        c00, c01, c02 = g11 * g22 - g12 * g12, g02 * g12 - g01 * g22, g01 * g12 - g02 * g11
        c11, c12, c22 = g00 * g22 - g02 * g02, g01 * g02 - g00 * g12, g00 * g11 - g01 * g01
        vx, vy, vz = tip_velocity
        inverse_det = 1.0 / (g00 * c00 + g01 * c01 + g02 * c02)
        x = (c00 * vx + c01 * vy + c02 * vz) * inverse_det
        y = (c01 * vx + c11 * vy + c12 * vz) * inverse_det
        z = (c02 * vx + c12 * vy + c22 * vz) * inverse_det
        angular_limit = self.config.body_angular_speed_limit_rad_s
        step_limit = self.config.body_step_speed_limit_m_s
        return (
            _clip(j00 * x + j10 * y + j20 * z, angular_limit),
            _clip(j01 * x + j11 * y + j21 * z, angular_limit),
            _clip(j02 * x + j12 * y + j22 * z, angular_limit),
            _clip(w * (j03 * x + j13 * y + j23 * z), step_limit),
        )


def _quat_multiply(a: Floats4, b: Floats4) -> Floats4:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def _quat_rotate(q: Floats4, v: Floats3) -> Floats3:
    """``q v q*`` for a unit quaternion (x, y, z, w)."""
    x, y, z, _ = _quat_multiply(_quat_multiply(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return x, y, z


def _quat_toward(start: Floats4, now: Floats4, zone_rad: float) -> Floats4:
    """``now`` if it is within ``zone_rad`` of ``start``, else the rotation on the zone's border toward it
    (the daemon's :func:`daemon.control.equations.bubble_rotation`, on quaternions)."""
    x, y, z, w = _quat_multiply((-start[0], -start[1], -start[2], start[3]), now)
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    sin_half = math.sqrt(x * x + y * y + z * z)
    if 2.0 * math.atan2(sin_half, w) <= zone_rad or sin_half < 1e-12:
        return now
    s, c = math.sin(0.5 * zone_rad) / sin_half, math.cos(0.5 * zone_rad)
    return _quat_multiply(start, (x * s, y * s, z * s, c))


def _quat_amplified(start: Floats4, now: Floats4, gain: float) -> Floats4:
    """``start * Exp(gain Log(start^-1 now))``: the turn since ``start`` scaled by ``gain`` (the daemon's
    :func:`daemon.control.equations.amplify_rotation`, on quaternions)."""
    x, y, z, w = _quat_multiply((-start[0], -start[1], -start[2], start[3]), now)
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    sin_half = math.sqrt(x * x + y * y + z * z)
    if sin_half < 1e-12:
        return start
    half = gain * math.atan2(sin_half, w)
    s = math.sin(half) / sin_half
    return _quat_multiply(start, (x * s, y * s, z * s, math.cos(half)))


def _floats3(values: np.ndarray) -> Floats3:
    return float(values[0]), float(values[1]), float(values[2])
