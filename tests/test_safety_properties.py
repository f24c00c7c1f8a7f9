"""Property tests of the whole control pipeline over arbitrary input sequences (safety catalogue, issue 4).

A hypothesis state machine drives the loopback daemon (``daemon.runtime.Daemon``: the fake robot,
``zenoh.enabled: false``, no simulated participant) tick by tick, on a Gen3 or a Jaco 2, in any of the
three modes, with the body and joystick sources replaced by scripted fakes. Between ticks it changes
what the fakes emit: by default a smooth body motion streamed every tick, interrupted at arbitrary
moments by NaN, signalling NaN, +-inf, huge and subnormal values, zero / non-unit / sign-flipped
quaternions, jumps of any size (one frame, or lasting), gaps, out-of-order, future and non-finite
receive stamps, malformed shapes and the adapter's health reports; joystick deflections (held and
refreshed, released, no longer refreshed, NaN / inf / huge), buttons (wired to commands in one
variant) and the device's health; operator commands (arm, disarm, stop, reattach, mode, a bad mode)
and robot faults (reported fault, frozen feedback, a failing read or send) at arbitrary ticks; and
the tick spacing (nominal, repeated times, short, late, long stalls, a step back).

:class:`RecordingRobot` sits between the pipeline and the fake robot and every command that reaches
the robot adapter is checked against what the safety layer promises:

- finite, one value per joint, ``|q_dot_i| <= min(model limit, control.joint_speed_limit_rad_s)``;
- ``|J(q)[:3] q_dot| <= control.cartesian_speed_limit_m_s`` and ``|J(q)[3:] q_dot| <=
  control.angular_speed_limit_rad_s`` at the joints read in that tick;
- the limiter's rate guarantee (its module docstring): ``out = g * r`` with ``g`` in (0, 1], ``g = 1``
  unless the tick reports ``output_rescaled``, and ``|r_i - previous_i| <= A * h``, ``A =
  max(joint acceleration, stop deceleration)``, ``h = clamp(dt, 0, min(loop.max_dt_s, 2 / rate))``;
  while stopping toward an input's zero deadline (the tick reports ``stop_deadline``) the ramp may be
  steeper, ``A = max(stop deceleration, the limiter's deadline_deceleration_rad_s2)``, never more;
  the only other way a command may change is a cut to exactly zero, and only while the status at the
  send is stopping, disarmed or fault, never armed;
- a controlled stop makes progress: ``max|out| <= max(max|previous| - stop_deceleration * h, 0)``;
- zero while the status is disarmed or fault, and zero before the first accepted arm.

And after every tick: the state message encodes and decodes to itself (``protocol.state``), its
status is the supervisor's, it is armed only after an accepted arm; the body pose it used is finite
and unit, and between two consecutive ticks that both use one it neither flips sign nor jumps beyond
``safety.jump_position_m`` times the largest frame-gap widening; once the status is disarmed or
fault the fake arm follows a zero command, and every stop that ends (armed / stopping -> disarmed /
fault) called the robot's ``stop()`` in that tick. Closing the daemon leaves the arm stopped.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule
from kit.safety_helpers import SettableBodySource, SettableJoystickSource

from adapters import registry
from adapters.base import JointFeedback, JoystickSample, PoseSample
from adapters.loopback.fake_robot import FakeRobot
from common.arrays import FloatArray
from common.rotations import quat_multiply
from daemon.clock import SimulatedClock
from daemon.commands.queue import CommandReply, CommandRequest
from daemon.config.models import Config
from daemon.runtime import Daemon
from protocol.state import PoseMessage, StateMessage, decode_state, encode_state

pytestmark = pytest.mark.slow  # hypothesis over whole pipeline runs

SNAN_LOW = struct.unpack("<d", struct.pack("<Q", 0x7FF0000000000001))[0]
SNAN_HIGH = struct.unpack("<d", struct.pack("<Q", 0x7FF4000000000000))[0]
NASTY_FLOATS = (
    math.nan, -math.nan, SNAN_LOW, SNAN_HIGH, math.inf, -math.inf, 1e300, -1e308,
    1.7976931348623157e308, 5e-324, -5e-324, 2.2250738585072014e-308, 0.0, -0.0,
)  # fmt: skip
nasty_floats = st.sampled_from(NASTY_FLOATS) | st.floats()

JOINT_SPEED_SLACK_RAD_S = 1e-12
TWIST_SLACK = 1e-9
RATE_SLACK_RAD_S = 1e-9
NON_FINITE_REASONS = ("command_non_finite", "previous_non_finite", "state_non_finite", "output_non_finite")

# Config variants: the defaults; faster caps and ramps at 100 Hz; 500 Hz with buttons wired to commands.
VARIANTS: tuple[dict[str, dict[str, Any]], ...] = (
    {},
    {
        "loop": {"rate_hz": 100.0},
        "control": {
            "joint_speed_limit_rad_s": 1.2,
            "cartesian_speed_limit_m_s": 0.25,
            "angular_speed_limit_rad_s": 1.0,
        },
        "safety": {"joint_acceleration_limit_rad_s2": 6.0, "stop_deceleration_rad_s2": 4.0},
    },
    {"loop": {"rate_hz": 500.0}, "safety": {"buttons": {"arm": 0, "stop": 1, "disarm": 2, "reattach": 3}}},
)


@dataclass(frozen=True)
class Sent:
    """One command that reached the robot adapter.

    Attributes:
        t_s: the tick's time [s]. command: the joint velocities [rad/s]. status: the supervisor's
        status at the moment of the send. positions_rad: the joints read in that tick [rad].
        raised: the adapter raised (the command reached it all the same).
    """

    t_s: float
    command: FloatArray
    status: str
    positions_rad: FloatArray
    raised: bool


class RecordingRobot:
    """Stands between the pipeline and the fake robot; keeps every command and the joints read."""

    def __init__(self, robot: FakeRobot, status: Callable[[], str]) -> None:
        self.robot = robot
        self._status = status
        self.sent: list[Sent] = []
        self.positions_rad = np.array(robot.description.start_joint_positions_rad, dtype=np.float64)
        self.failed = False  # a read or send raised, and no send has succeeded since

    def open(self) -> None:
        self.robot.open()

    def close(self) -> None:
        self.robot.close()

    def stop(self) -> None:
        self.robot.stop()

    def read_feedback(self, now_s: float) -> JointFeedback:
        try:
            feedback = self.robot.read_feedback(now_s)
        except Exception:
            self.failed = True
            raise
        self.positions_rad = np.array(feedback.positions_rad, dtype=np.float64)
        return feedback

    def send_joint_velocities(self, velocities_rad_s: FloatArray, now_s: float) -> None:
        command = np.array(velocities_rad_s, dtype=np.float64)
        status = self._status()
        try:
            self.robot.send_joint_velocities(velocities_rad_s, now_s)
        except Exception:
            self.failed = True
            self.sent.append(Sent(now_s, command, status, self.positions_rad.copy(), raised=True))
            raise
        self.failed = False
        self.sent.append(Sent(now_s, command, status, self.positions_rad.copy(), raised=False))


def within_one_rate_step(previous: FloatArray, out: FloatArray, bound: float, rescaled: bool) -> bool:
    """Whether ``out = g * r`` with ``|r - previous| <= bound`` per joint, for ``g = 1`` or (if
    ``rescaled``) some ``g`` in (0, 1]: the limiter's rate guarantee seen from outside."""
    if bool(np.all(np.abs(out - previous) <= bound)):
        return True
    if not rescaled:
        return False
    # s = 1 / g >= 1 must satisfy previous_i - bound <= s * out_i <= previous_i + bound on every joint.
    low, high = 1.0, math.inf
    for out_i, previous_i in zip(out.tolist(), previous.tolist(), strict=True):
        if out_i == 0.0:
            if abs(previous_i) > bound:
                return False
            continue
        a, b = (previous_i - bound) / out_i, (previous_i + bound) / out_i
        low, high = max(low, min(a, b)), min(high, max(a, b))
    return low <= high * (1.0 + 1e-12)


def finite(*values: float) -> bool:
    return all(math.isfinite(value) for value in values)


def _note(value: str) -> None:
    """A hypothesis event (shown with --hypothesis-show-statistics), outside a test a no-op."""
    if currently_in_test_context():
        event(value)


def _rotated(quat_xyzw: FloatArray, rotation_vector: FloatArray) -> FloatArray:
    angle = float(np.linalg.norm(rotation_vector))
    if angle < 1e-15:
        return quat_xyzw
    axis = rotation_vector / angle
    delta = np.array([*(math.sin(angle / 2.0) * axis), math.cos(angle / 2.0)])
    result = quat_multiply(delta, quat_xyzw)
    return np.asarray(result / np.linalg.norm(result), dtype=np.float64)


def vec3_in(bound: float) -> st.SearchStrategy[tuple[float, float, float]]:
    return st.tuples(st.floats(-bound, bound), st.floats(-bound, bound), st.floats(-bound, bound))


stamps_off = st.sampled_from((math.nan, math.inf, -math.inf, 1e300)) | st.floats(-5.0, 1e3)
# A run of ticks: (odd, [(choice, fraction), ...]). One run in four has odd spacing (see
# PipelineSafety._dt_s); the others tick at the nominal rate, so that sessions arm and move.
Ticks = tuple[int, list[tuple[int, float]]]
steps = st.tuples(st.integers(0, 99), st.floats(0.0, 1.0))
some_ticks = st.tuples(st.integers(0, 3), st.lists(steps, max_size=8))
many_ticks = st.tuples(st.integers(0, 3), st.lists(steps, min_size=1, max_size=40))

# Each event is (method suffix, *arguments) for PipelineSafety.body_<suffix> / joystick_<suffix>.
BODY_EVENTS = st.one_of(
    st.tuples(st.just("moves"), vec3_in(0.4), vec3_in(1.5)),
    st.tuples(st.just("stream"), st.booleans()),
    st.tuples(st.just("health"), st.sampled_from((None, None, "occluded", "no_frames", "relocalized"))),
    st.tuples(st.just("bad_value"), st.integers(0, 6), nasty_floats),
    st.tuples(
        st.just("quat_scaled"), st.sampled_from((0.0, -1.0, 0.5, 1.02, 1.005, 1e300)) | st.floats(0, 3)
    ),
    st.tuples(st.just("sign_flip")),
    st.tuples(st.just("jump"), vec3_in(2e3) | vec3_in(0.2), vec3_in(4.0), st.booleans()),
    st.tuples(st.just("odd_stamp"), stamps_off, st.integers(-(2**40), 2**63)),
    st.tuples(st.just("wrong_shape"), st.sampled_from(((2,), (4,), (3, 1), (0,))), st.booleans()),
)
JOYSTICK_EVENTS = st.one_of(
    st.tuples(st.just("hold"), vec3_in(1.5)),
    st.tuples(st.just("release")),
    st.tuples(st.just("freeze")),
    st.tuples(st.just("bad_value"), st.integers(0, 2), nasty_floats),
    st.tuples(st.just("odd_stamp"), stamps_off),
    st.tuples(st.just("buttons"), st.lists(st.booleans(), max_size=5).map(tuple)),
    st.tuples(st.just("garbled_buttons"), st.sampled_from(((2,), ("1",), (None,), (True,) * 65))),
    st.tuples(st.just("health"), st.sampled_from((None, None, "unplugged", "stuck"))),
)
COMMANDS = st.tuples(
    st.sampled_from(("arm", "arm", "arm", "disarm", "disarm", "stop", "reattach", "mode", "explode")),
    st.sampled_from((None, "joystick", "body", "dual", "bogus", "")),
)
# Faults are rare (most draws do nothing): a fault ends the motion until cleared and re-armed.
ROBOT_EVENTS = st.sampled_from(
    ("none", "none", "none", "none", "clear_fault", "unfreeze", "fault", "freeze", "fault_and_clear")
)


class PipelineSafety(RuleBasedStateMachine):
    """The loopback daemon under arbitrary inputs, commands, faults and tick times.

    The event methods (``body_*``, ``joystick_*``, ``operator``, ``robot``) change what the fakes do
    from the next tick on; every rule then runs some ticks (:meth:`tick`), and every tick is checked.
    """

    def __init__(self) -> None:
        super().__init__()
        self.daemon: Daemon | None = None

    # -- set-up ----------------------------------------------------------------------------------

    @initialize(
        robot_model=st.sampled_from(("gen3", "jaco2")),
        mode=st.sampled_from(("joystick", "body", "dual")),
        variant=st.integers(0, len(VARIANTS) - 1),
        keen=st.integers(0, 4).map(bool),
        velocity=vec3_in(0.3),
        angular=vec3_in(1.0),
    )
    def setup(
        self,
        robot_model: str,
        mode: str,
        variant: int,
        keen: bool = True,
        velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
        angular: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """The daemon; ``keen``: the operator re-arms (and clears faults) by itself now and then."""
        overrides = VARIANTS[variant]
        document: dict[str, Any] = {
            "zenoh": {"enabled": False},
            "simulated_operator": {"arm_after_s": None},
            "robot": {"model": robot_model},
            "loop": dict(overrides.get("loop", {})),
            "control": {"mode": mode, **overrides.get("control", {})},
            "safety": dict(overrides.get("safety", {})),
        }
        self.config = Config.model_validate(document)
        self.clock = SimulatedClock()
        # Sources whose newest sample (any object at all, as the fuzzing draws it) the test sets, and
        # the fake arm behind a recorder: handed to the daemon as it builds its slots.
        self.body = SettableBodySource()
        self.joystick = SettableJoystickSource()
        robots: list[RecordingRobot] = []

        def create(slot: str, slot_config: Any, context: registry.AdapterContext) -> Any:
            if slot == "body":
                return self.body
            if slot == "joystick":
                return self.joystick
            fake = registry.create(slot, slot_config, context)
            assert isinstance(fake, FakeRobot)
            robots.append(RecordingRobot(fake, lambda: self.pipeline.supervisor.status))
            return robots[-1]

        self.daemon = Daemon(self.config, self.clock, create_adapter=create)
        pipeline = self.daemon.pipeline
        self.pipeline = pipeline
        (self.robot,) = robots
        self.fake = self.robot.robot
        self.armed_once = False
        pipeline.on_command.append(self._command_done)

        model = self.daemon.model
        control, safety = self.config.control, self.config.safety
        self.model = model
        self.joint_caps = np.minimum(model.velocity_limits_rad_s, control.joint_speed_limit_rad_s)
        self.largest_acceleration = max(
            safety.joint_acceleration_limit_rad_s2, safety.stop_deceleration_rad_s2
        )
        # A stop aimed at an input's zero deadline may ramp faster than the normal stop, up to this.
        self.deadline_deceleration = max(
            safety.stop_deceleration_rad_s2, pipeline.output_limits.deadline_deceleration_rad_s2
        )
        self.longest_step_s = min(self.config.loop.max_dt_s, 2.0 / self.config.loop.rate_hz)

        self.t_s = 0.0
        self.last_step_s: float | None = None
        self.previous = np.zeros(model.joint_count)
        self.status = "disarmed"
        self.ticks = 0
        self.reasons_seen: set[str] = set()
        self.last_body: PoseMessage | None = None
        # The body: a smooth motion streamed every tick unless interrupted.
        self.position = np.array([0.9, 0.1, 0.9])
        self.quat = np.array([0.0, 0.0, 0.0, 1.0])
        self.velocity = np.array(velocity)
        self.angular_velocity = np.array(angular)
        self.keen = keen
        self.streaming = True
        self.frame = 0
        self.body_override: Callable[[float], Any] | None = None
        # The joystick: silent at rest unless a deflection is held (and refreshed).
        self.held: FloatArray | None = None
        self.refreshing = True
        self.buttons: tuple[bool, ...] = ()
        self.joystick_due = True  # the device's first report, at rest
        self.joystick_override: Callable[[float], Any] | None = None

    def _command_done(self, request: CommandRequest, reply: CommandReply) -> None:
        if request.name == "arm" and reply.accepted:
            self.armed_once = True

    def teardown(self) -> None:
        if self.daemon is None:
            return
        self.daemon.close()
        # Every exit path stops the arm.
        assert not np.any(self.fake.active_command_rad_s)
        _note(f"ticks {10 * (self.ticks // 10)}-")

    # -- rules -------------------------------------------------------------------------------------

    @rule(ticks=many_ticks)
    def time_passes(self, ticks: Ticks) -> None:
        self.tick(ticks)

    @rule(body_event=BODY_EVENTS, ticks=some_ticks)
    def body_changes(self, body_event: tuple[Any, ...], ticks: Ticks) -> None:
        getattr(self, f"body_{body_event[0]}")(*body_event[1:])
        self.tick(ticks)

    @rule(joystick_event=JOYSTICK_EVENTS, ticks=some_ticks)
    def joystick_changes(self, joystick_event: tuple[Any, ...], ticks: Ticks) -> None:
        getattr(self, f"joystick_{joystick_event[0]}")(*joystick_event[1:])
        self.tick(ticks)

    @rule(command=COMMANDS, ticks=some_ticks)
    def operator_acts(self, command: tuple[str, str | None], ticks: Ticks) -> None:
        self.operator(*command)
        self.tick(ticks)

    @rule(action=ROBOT_EVENTS, ticks=some_ticks)
    def robot_acts(self, action: str, ticks: Ticks) -> None:
        self.robot_event(action)
        self.tick(ticks)

    # Late in a session only: after a failed read or send nothing is sent until the fault is cleared.
    @precondition(lambda self: self.ticks > 200)
    @rule(operation=st.sampled_from(("read", "send")), ticks=some_ticks)
    def robot_connection_lost(self, operation: str, ticks: Ticks) -> None:
        self.fake.fail_next(operation, "connection lost")
        self.tick(ticks)

    @precondition(lambda self: self.daemon is not None)
    @invariant()
    def nothing_moves_before_an_arm(self) -> None:
        if not self.armed_once:
            assert not np.any(self.fake.active_command_rad_s)

    # -- time ------------------------------------------------------------------------------------

    def _dt_s(self, odd: bool, choice: int, fraction: float) -> float:
        nominal_s = 1.0 / self.config.loop.rate_hz
        if not odd or choice < 50:
            return nominal_s
        if choice < 65:
            return 0.0  # a repeated time
        if choice < 85:
            return 0.05 * fraction  # early or late
        if choice < 95:
            return 0.05 + 3.0 * fraction  # a stall
        return -0.002  # a step back (the pipeline must treat it as no time)

    def tick(self, ticks: Ticks) -> None:
        """Run one pipeline step per ``(choice, fraction)``, at the spacing they select."""
        odd_run, spacing = ticks
        for choice, fraction in spacing:
            dt_s = self._dt_s(odd_run == 0, choice, fraction)
            self.t_s += dt_s
            if self.t_s > self.clock.now():
                self.clock.advance(self.t_s - self.clock.now())
            self._emit_inputs(max(dt_s, 0.0))
            if self.keen and self.ticks % 25 == 0:
                # A keen operator: arms whenever stopped, acknowledges a fault (disarm clears it).
                if self.status == "disarmed":
                    self.operator("arm")
                elif self.status == "fault":
                    self.operator("disarm")
            self._step_and_check(self.t_s)

    def _emit_inputs(self, dt_s: float) -> None:
        t_s = self.t_s
        self.position = self.position + self.velocity * dt_s
        self.quat = _rotated(self.quat, self.angular_velocity * dt_s)
        if self.body_override is not None:
            self.frame += 1
            self.body.sample = self.body_override(t_s)
            self.body_override = None
        elif self.streaming:
            self.frame += 1
            self.body.sample = PoseSample(
                self.position.copy(), self.quat.copy(), t_s, t_s + 100.0, self.frame
            )
        if self.joystick_override is not None:
            self.joystick.sample = self.joystick_override(t_s)
            self.joystick_override = None
        elif self.held is not None and self.refreshing:
            self.joystick.sample = JoystickSample(self.held.copy(), self.buttons, t_s)
        elif self.joystick_due:
            deflection = np.zeros(3) if self.held is None else self.held.copy()
            self.joystick.sample = JoystickSample(deflection, self.buttons, t_s)
        self.joystick_due = False

    # -- body events ---------------------------------------------------------------------------------

    def body_moves(self, velocity: tuple[float, float, float], angular: tuple[float, float, float]) -> None:
        """The person moves: a linear [m/s] and angular [rad/s] velocity from now on."""
        self.velocity = np.array(velocity)
        self.angular_velocity = np.array(angular)

    def body_stream(self, streaming: bool) -> None:
        """A gap (Motive paused, occlusion: no new sample at all) or the stream back."""
        self.streaming = streaming

    def body_health(self, reason: str | None) -> None:
        self.body.health_text = reason

    def body_bad_value(self, index: int, number: float) -> None:
        """One frame with one coordinate (0-2 position, 3-6 quaternion) replaced."""
        position, quat, frame = self.position.copy(), self.quat.copy(), self.frame + 1
        if index < 3:
            position[index] = number
        else:
            quat[index - 3] = number
        self.body_override = lambda t_s: PoseSample(position, quat, t_s, None, frame)

    def body_quat_scaled(self, scale: float) -> None:
        """A zero quaternion (scale 0), a sign flip (-1), a slightly or badly non-unit one."""
        position, quat, frame = self.position.copy(), self.quat * scale, self.frame + 1
        self.body_override = lambda t_s: PoseSample(position, quat, t_s, None, frame)

    def body_sign_flip(self) -> None:
        """The tracker starts reporting -q for q (same rotation): no spike may follow."""
        self.quat = -self.quat

    def body_jump(
        self, offset: tuple[float, float, float], rotation: tuple[float, float, float], lasting: bool
    ) -> None:
        """A tracking jump [m, rad] for one frame, or a lasting one (a marker swap, a real move)."""
        position = self.position + np.array(offset)
        quat = _rotated(self.quat, np.array(rotation))
        if lasting:
            self.position, self.quat = position, quat
            return
        frame = self.frame + 1
        self.body_override = lambda t_s: PoseSample(position, quat, t_s, None, frame)

    def body_odd_stamp(self, offset_s: float, frame_step: int) -> None:
        """A receive stamp in the past (out of order), the future, or non-finite; odd frame numbers."""
        position, quat, frame = self.position.copy(), self.quat.copy(), self.frame + frame_step
        self.body_override = lambda t_s: PoseSample(position, quat, t_s + offset_s, math.nan, frame)

    def body_wrong_shape(self, shape: tuple[int, ...], on_quat: bool) -> None:
        position, quat = self.position.copy(), self.quat.copy()
        wrong = np.full(shape, 0.5)
        self.body_override = lambda t_s: PoseSample(
            position if on_quat else wrong, wrong if on_quat else quat, t_s, None, None
        )

    # -- joystick events -----------------------------------------------------------------------------

    def joystick_hold(self, deflection: tuple[float, float, float]) -> None:
        """A deflection held (and refreshed every tick, as a SpaceMouse repeats it)."""
        self.held = np.array(deflection)
        self.refreshing = True

    def joystick_release(self) -> None:
        self.held = None
        self.joystick_due = True

    def joystick_freeze(self) -> None:
        """The device stops refreshing a held value (a stuck report, an unplug the host missed)."""
        self.refreshing = False

    def joystick_bad_value(self, index: int, number: float) -> None:
        deflection = np.zeros(3) if self.held is None else self.held.copy()
        deflection[index] = number
        buttons = self.buttons
        self.joystick_override = lambda t_s: JoystickSample(deflection, buttons, t_s)

    def joystick_odd_stamp(self, offset_s: float) -> None:
        deflection = np.full(3, 0.8) if self.held is None else self.held.copy()
        buttons = self.buttons
        self.joystick_override = lambda t_s: JoystickSample(deflection, buttons, t_s + offset_s)

    def joystick_buttons(self, buttons: tuple[bool, ...]) -> None:
        self.buttons = buttons
        self.joystick_due = True

    def joystick_garbled_buttons(self, buttons: tuple[object, ...]) -> None:
        self.joystick_override = lambda t_s: JoystickSample(np.zeros(3), buttons, t_s)  # type: ignore[arg-type]

    def joystick_health(self, reason: str | None) -> None:
        self.joystick.health_text = reason

    # -- the operator and the robot ---------------------------------------------------------------

    def operator(self, name: str, argument: str | None = None) -> None:
        self.pipeline.commands.submit(name, argument if name == "mode" else None, "test")

    def robot_event(self, action: str) -> None:
        if action == "none":
            return
        if action == "fault":
            self.fake.inject_fault("overcurrent on joint 3")
        elif action in ("clear_fault", "fault_and_clear"):
            if action == "fault_and_clear":
                self.fake.inject_fault("brief fault")
            self.fake.inject_fault(None)
        else:
            self.fake.freeze_feedback(action == "freeze")

    # -- one tick and its checks --------------------------------------------------------------------

    def _step_and_check(self, t_s: float) -> None:
        pipeline = self.pipeline
        sent_before = len(self.robot.sent)
        stops_before = self.fake.stops_received
        status_before = self.status
        state = pipeline.step(t_s)
        self.ticks += 1
        new = self.robot.sent[sent_before:]
        assert len(new) <= 1
        if not self.robot.failed:
            assert len(new) == 1, "every tick sends one command unless the robot adapter failed"
        h_s = 0.0 if self.last_step_s is None else min(max(t_s - self.last_step_s, 0.0), self.longest_step_s)
        self.last_step_s = t_s
        for sent in new:
            self._check_command(sent, state, h_s)
            # A send that raised reached nothing: the state shows zero, the next ramp starts at zero.
            reached = np.zeros_like(sent.command) if sent.raised else sent.command
            assert state.joint_velocity_command == tuple(reached.tolist())
            self.previous = reached
        self._check_state(state)
        self.reasons_seen.update(state.reasons)
        self.status = state.status
        if self.status in ("disarmed", "fault"):
            assert not np.any(self.fake.active_command_rad_s), "stopped, but the arm follows a command"
            if status_before in ("armed", "stopping"):
                assert self.fake.stops_received > stops_before, "a stop ended without robot.stop()"
        _note(f"status {self.status}")
        if state.stop_reason is not None:
            _note(f"{state.status}: {state.stop_reason.split(':')[0]}")

    def _check_command(self, sent: Sent, state: StateMessage, h_s: float) -> None:
        command, control = sent.command, self.config.control
        assert command.shape == (self.model.joint_count,)
        assert bool(np.all(np.isfinite(command))), f"non-finite command {command}"
        assert bool(np.all(np.abs(command) <= self.joint_caps + JOINT_SPEED_SLACK_RAD_S)), (
            f"joint speed {command} over the caps {self.joint_caps}"
        )
        _, jacobian = self.model.effector_pose_and_jacobian(sent.positions_rad)
        twist = jacobian @ command
        linear, angular = float(np.linalg.norm(twist[:3])), float(np.linalg.norm(twist[3:]))
        assert linear <= control.cartesian_speed_limit_m_s + TWIST_SLACK, f"linear speed {linear} m/s"
        assert angular <= control.angular_speed_limit_rad_s + TWIST_SLACK, f"angular speed {angular} rad/s"

        moving = bool(np.any(command))
        if sent.status in ("disarmed", "fault"):
            assert not moving, f"non-zero command {command} while {sent.status}"
        if moving:
            assert self.armed_once, f"non-zero command {command} before any accepted arm"
            _note("moving")
        cut = not moving and sent.status != "armed"
        if not cut:
            acceleration = self.largest_acceleration
            if sent.status == "stopping" and "stop_deadline" in state.reasons:
                acceleration = max(acceleration, self.deadline_deceleration)
                _note("stop to a deadline")
            bound = acceleration * h_s + RATE_SLACK_RAD_S
            rescaled = "output_rescaled" in state.reasons
            assert within_one_rate_step(self.previous, command, bound, rescaled), (
                f"{self.previous} -> {command} in {h_s} s (status {sent.status}, reasons {state.reasons})"
            )
        elif bool(np.any(self.previous)):
            _note("stop cut")
        if sent.status == "stopping" and not any(r in state.reasons for r in NON_FINITE_REASONS):
            deceleration = self.config.safety.stop_deceleration_rad_s2
            allowed = max(float(np.abs(self.previous).max()) - deceleration * h_s, 0.0)
            assert float(np.abs(command).max()) <= allowed + RATE_SLACK_RAD_S, (
                f"a controlled stop went from {self.previous} to {command} in {h_s} s"
            )

    def _check_state(self, state: StateMessage) -> None:
        decoded = decode_state(encode_state(state))
        assert decoded.model_dump() == state.model_dump()
        assert state.status == self.pipeline.status
        if state.status == "armed":
            assert self.armed_once
        body, previous = state.body_pose_in_world, self.last_body
        if body is not None:
            assert finite(*body.position, *body.quat_xyzw)
            assert abs(float(np.linalg.norm(body.quat_xyzw)) - 1.0) <= 1e-9
        if body is not None and previous is not None:
            # The guard's promises, seen in two consecutive ticks that both use the body: no sign
            # flip of the quaternion, and no jump beyond the (frame-gap-widened) threshold.
            assert float(np.dot(body.quat_xyzw, previous.quat_xyzw)) >= 0.0, "quaternion sign flip"
            jump_m = float(np.linalg.norm(np.subtract(body.position, previous.position)))
            assert jump_m <= self.config.safety.jump_position_cap_m + 1e-9, f"jump {jump_m} m"
        self.last_body = body


PipelineSafety.TestCase.settings = settings(
    max_examples=70,
    stateful_step_count=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
TestPipelineSafety = PipelineSafety.TestCase


# -- the machine's own coverage: a fixed script that must reach motion, caps and a stop -------------


def _scripted(mode: str, robot_model: str) -> PipelineSafety:
    machine = PipelineSafety()
    machine.setup(robot_model=robot_model, mode=mode, variant=1, keen=False)
    return machine


def _status(machine: PipelineSafety) -> str:
    return str(machine.pipeline.status)


NOMINAL = (0, 0.0)


def nominal(count: int) -> Ticks:
    return (1, [NOMINAL] * count)


def test_a_plain_session_arms_moves_at_the_caps_and_stops() -> None:
    """Without this the properties above could hold vacuously (nothing ever armed or moved)."""
    reasons: set[str] = set()
    for mode, robot_model in (("joystick", "gen3"), ("body", "jaco2"), ("dual", "gen3")):
        machine = _scripted(mode, robot_model)
        try:
            machine.tick(nominal(15))  # the body is acquired (10 consistent frames)
            machine.operator("arm")
            machine.tick(nominal(1))
            assert _status(machine) == "armed"
            machine.joystick_hold((1.0, 0.5, -0.3))
            machine.body_moves((0.3, -0.2, 0.1), (0.0, 0.0, 0.8))
            machine.tick(nominal(60))
            assert any(np.any(sent.command) for sent in machine.robot.sent), f"{mode}: nothing moved"
            machine.body_stream(False)  # the body goes silent: a stop in body and dual mode
            machine.joystick_freeze()  # and the joystick stops refreshing: a stop in joystick mode
            machine.tick(nominal(40))
            assert _status(machine) == "disarmed"
            assert not np.any(machine.fake.active_command_rad_s)
            reasons |= machine.reasons_seen
        finally:
            machine.teardown()
    assert {"cartesian_speed_capped", "speed_limited"} <= reasons
    assert {"stop_ramp", "body_stale", "joystick_stale"} <= reasons


def test_after_a_cleared_robot_error_armed_means_commands_reach_the_robot() -> None:
    """Once the operator has cleared a robot error, "armed" means commands reach the arm again."""
    machine = _scripted("joystick", "gen3")
    try:
        machine.tick(nominal(5))
        machine.fake.fail_next("read", "connection lost")
        machine.tick(nominal(2))
        assert _status(machine) == "fault"
        machine.operator("disarm")  # the operator acknowledges; the robot answers again
        machine.tick(nominal(2))
        machine.operator("arm")
        machine.tick(nominal(2))
        if _status(machine) != "armed":
            return  # refusing to arm on a failed adapter would be a fix as well
        sent_before = len(machine.robot.sent)
        machine.joystick_hold((1.0, 0.0, 0.0))
        machine.tick(nominal(30))
        state = machine.pipeline.last_state
        assert state is not None and state.status == "armed" and any(state.joint_velocity_command)
        assert len(machine.robot.sent) > sent_before, "armed and commanding, but nothing is sent"
    finally:
        machine.teardown()


def test_a_failing_display_does_not_escape_the_control_loop() -> None:
    machine = _scripted("joystick", "gen3")

    def publisher_on_a_closed_session(state: StateMessage) -> None:
        raise RuntimeError("session closed")

    machine.pipeline.displays.append(publisher_on_a_closed_session)
    try:
        machine.tick(nominal(3))  # pipeline.step must not raise
    finally:
        machine.teardown()
