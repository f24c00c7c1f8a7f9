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
- always sways a little while standing;
- asks to arm the daemon shortly after the session starts (``arm_after_s``), through the same
  command queue as a button or the command line, and again every 0.5 s until armed once; after a
  stop it never re-arms by itself (re-arming is a person's explicit act);
- in a study session (:meth:`SimulatedOperator.join_session`, then every session message through
  :meth:`SimulatedOperator.observe_session`) it is told when to arm, as the experimenter would tell
  a participant: ``arm_after_s`` after the familiarisation or a trial begins, and again after any
  stop within them. In the familiarisation it reaches for practice points near where it started,
  presses ``gain`` through every gain of the list and on to its choice (seeded), then ``keep``s it.

Speeds are bounded, movements are smoothed (first order), and the whole run is deterministic for a
seed. The operator's own dynamics advance on a fixed 5 ms step, independent of the loop rate.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from adapters.base import JoystickSample, PoseSample
from adapters.joystick_mapping import JoystickMappingConfig, axes_matrix
from adapters.loopback.config import SimulatedOperatorConfig
from apps.participant.thorax import Posture, Stance, Sway, marker_pose, tip_jacobian
from protocol.session import SessionMessage
from protocol.state import StateMessage

STEP_S = 0.005
SMOOTHING_S = 0.12  # time constant of the trunk's and hand's motor response [s]
SETTLED_RATE = 0.05  # posture rate under which the body is "settled" [rad/s]
POSTURE_LIMITS = np.array([0.8, 0.5, 0.4])  # yaw, pitch, roll bounds [rad]
ARM_RETRY_S = 0.5  # how often the participant asks again while the daemon refuses to arm [s]
PRACTICE_REACH_M = 0.06  # familiarisation: practice points within this of where the arm started [m]
PRACTICE_POINT_S = 2.0  # ... a new one this often [s]
SESSION_STREAM = 9  # the session choices' own random stream: the reaching draws stay as outside sessions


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
    point: np.ndarray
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
    """

    def __init__(
        self,
        config: SimulatedOperatorConfig,
        joystick_mapping: JoystickMappingConfig,
        submit_command: Callable[..., object] | None = None,
    ) -> None:
        self.config = config
        self._submit_command = submit_command
        self._next_arm_request_s: float | None = None
        self._has_been_armed = False
        self._rng = np.random.default_rng(config.seed)
        self._sway = Sway(self._rng, config.sway_rad, config.sway_m)
        self._device_to_world = axes_matrix(joystick_mapping.axes_in_world)
        self._stance: Stance | None = None
        self._posture = np.zeros(4)
        self._posture_rate = np.zeros(4)
        self._deflection = np.zeros(3)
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
            self._t_s = state.t
        self._seen.append(state)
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
                state.t, center, choice, needed, interval_s, state.t + interval_s, center.copy()
            )
        if state.t >= practice.point_until_s:
            offset = self._session_rng.uniform(-1.0, 1.0, 3) * PRACTICE_REACH_M
            practice.point = practice.center + offset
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

    def _aim(self, state: StateMessage) -> tuple[int, np.ndarray] | None:
        """The target index and position the participant reaches for: the shown target, or in a
        familiarisation its practice point (negative indices)."""
        if state.target is not None:
            return state.target.index, np.array(state.target.position_in_world)
        practice = self._practice
        session = self._session
        if practice is not None and session is not None and session.phase == "familiarisation":
            return -practice.point_count, practice.point
        return None

    # What the devices report ---------------------------------------------------------------
    def body_pose(self, now_s: float) -> PoseSample | None:
        """Thorax marker pose at ``now_s``, or None before the participant has arrived."""
        self._advance(now_s)
        if self._stance is None:
            return None
        pose = marker_pose(self._stance, Posture.from_array(self._posture), self._sway.at(now_s))
        return PoseSample(pose.position, pose.quat_xyzw, receive_time_s=now_s)

    def joystick(self, now_s: float) -> JoystickSample:
        """Joystick deflection in device axes at ``now_s`` (zero while the hand rests)."""
        self._advance(now_s)
        return JoystickSample(np.clip(self._deflection, -1.0, 1.0), (False, False), receive_time_s=now_s)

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
        state = self._perceived(t_s)
        wanted_rate = np.zeros(4)
        wanted_deflection = np.zeros(3)
        aim = None if state is None else self._aim(state)
        if state is not None and aim is not None:
            index, position = aim
            if index != self._target_index:
                self._target_index = index
                low, high = self.config.reaction_time_s
                self._react_at_s = t_s + float(self._rng.uniform(low, high))
                self._settled_since_s = None
            if t_s >= self._react_at_s:
                error = position - np.array(state.desired_position_in_world)
                wanted_rate, wanted_deflection = self._decide(state, error, t_s)
        alpha = 1.0 - np.exp(-STEP_S / SMOOTHING_S)
        self._posture_rate += alpha * (wanted_rate - self._posture_rate)
        self._deflection += alpha * (wanted_deflection - self._deflection)
        self._posture = self._posture + self._posture_rate * STEP_S
        self._posture[:3] = np.clip(self._posture[:3], -POSTURE_LIMITS, POSTURE_LIMITS)
        step_range = self.config.body_step_range_m
        self._posture[3] = float(np.clip(self._posture[3], -step_range, step_range))

    def _decide(self, state: StateMessage, error: np.ndarray, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Posture rate [rad/s, m/s] and joystick deflection wanted for the perceived error [m]."""
        mode = state.mode
        rate = np.zeros(4)
        deflection = np.zeros(3)
        if mode in ("body", "dual") and self._stance is not None:
            # Dual mode: the participants turned but did not step; the joystick did the depth.
            step_weight = 0.3 if mode == "body" else 0.0
            gain = self.config.body_gain_per_s * (1.0 if self._settled_since_s is None else 0.5)
            rate = self._body_rate(self._stance, np.array(state.link_in_body), error * gain, step_weight)
            moving = float(np.max(np.abs(self._posture_rate[:3]))) > SETTLED_RATE
            if not moving and self._settled_since_s is None and t_s - self._react_at_s > 0.3:
                self._settled_since_s = t_s
        if mode == "joystick" or (mode == "dual" and self._settled_since_s is not None):
            push = np.clip(error / self.config.joystick_full_deflection_error_m, -1.0, 1.0)
            deflection = np.clip(self._device_to_world.T @ push, -1.0, 1.0)
        return rate, deflection

    def _body_rate(
        self, stance: Stance, link_in_body: np.ndarray, tip_velocity: np.ndarray, step_weight: float
    ) -> np.ndarray:
        """Weighted damped least squares from a wanted tip velocity to a posture rate, bounded."""
        jacobian = tip_jacobian(stance, Posture.from_array(self._posture), link_in_body)
        weights = np.diag([1.0, 1.0, 1.0, step_weight])
        gram = jacobian @ weights @ jacobian.T + 1e-4 * np.eye(3)
        rate = weights @ jacobian.T @ np.linalg.solve(gram, tip_velocity)
        angular_limit = self.config.body_angular_speed_limit_rad_s
        rate[:3] = np.clip(rate[:3], -angular_limit, angular_limit)
        rate[3] = float(
            np.clip(rate[3], -self.config.body_step_speed_limit_m_s, self.config.body_step_speed_limit_m_s)
        )
        return np.asarray(rate, dtype=np.float64)
