"""daemon.pipeline.ControlPipeline.step driven with explicit times.

Two set-ups:

- the loopback daemon (``daemon.runtime.Daemon`` with ``zenoh.enabled: false``: the fake robot and the
  simulated operator), with a recorder between the pipeline and the fake arm, run for 10 simulated
  seconds per mode: it starts disarmed and still, the participant arms it after ~0.3 s, every command
  is finite and under the caps, every state message is consistent;
- a scripted input seam (:class:`safety_helpers.ScriptedInputs`: scripted body pose and joystick
  velocity through the real input guards) for the cases a person would not produce on demand: a
  still body, a lost body, a long tick, a mode switch at a chosen instant.

The input seam itself (:class:`daemon.sense.input_frame.LiveInputs`: the guards' acquisition,
freshness and rest rules) is tested at the end with small scripted sources.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import pytest
from kit.robot_tap import RobotTap, tapping
from kit.safety_helpers import (
    RecordingRobot,
    ScriptedInputs,
    SettableBodySource,
    SettableJoystickSource,
    arm,
    assert_commands_within_caps,
    assert_still_until_armed,
    mode_config,
    scripted_pipeline,
)
from numpy.testing import assert_allclose

from adapters.base import JoystickSample, PoseSample
from adapters.joystick_mapping import JoystickMappingConfig
from adapters.loopback.fake_robot import FakeRobot
from common.arrays import FloatArray
from common.rotations import RigidPose, axis_angle_to_matrix, quat_to_matrix
from common.vocabulary import ControlMode
from daemon.clock import SimulatedClock
from daemon.config.models import Config
from daemon.control.robot_model import RobotModel
from daemon.pipeline import ControlPipeline
from daemon.runtime import Daemon
from daemon.sense.input_frame import InputFrame, LiveInputs
from daemon.task.targets import trial_targets
from daemon.task.trial import Trial
from protocol.state import StateMessage, decode_state, encode_state

pytestmark = pytest.mark.slow  # 10 s simulated trials, four arms and modes

TICK_S = 0.005
# A healthy loopback run: before the arm only the body's acquisition is reported; once armed only
# the output stages may act (no input problem, no stop, no latch).
REASONS_BEFORE_ARM = {"body_missing", "body_acquiring"}
REASONS_WHILE_ARMED = {"speed_limited", "cartesian_speed_capped", "acceleration_limited"}
SPEED_REASONS = {"speed_limited", "cartesian_speed_capped"}


@dataclass
class LoopbackRun:
    config: Config
    model: RobotModel
    states: list[StateMessage]
    recorder: RecordingRobot
    trial: Trial
    reached: list[int] = field(default_factory=list)

    @property
    def first_armed(self) -> int:
        return next(k for k, state in enumerate(self.states) if state.status == "armed")


def _loopback_run(mode: ControlMode, robot_model: str, duration_s: float) -> LoopbackRun:
    config = Config.model_validate(
        {"zenoh": {"enabled": False}, "control": {"mode": mode}, "robot": {"model": robot_model}}
    )
    clock = SimulatedClock()
    taps: list[RobotTap] = []
    with Daemon(config, clock, create_adapter=tapping(taps)) as daemon:
        (recorder,) = taps
        assert isinstance(recorder.inner, FakeRobot)
        assert [event.kind for event in recorder.events] == ["stop"]  # to an arm it has just opened
        recorder.forget()
        reached: list[int] = []
        daemon.pipeline.on_target_reached.append(lambda result: reached.append(result.index))
        states = []
        for k in range(round(duration_s / TICK_S)):
            states.append(daemon.pipeline.step(k * TICK_S))
            clock.advance(TICK_S)  # the clock in step with the ticks (the fake robot's stop() reads it)
        assert daemon.pipeline.trial is not None
        return LoopbackRun(config, daemon.model, states, recorder, daemon.pipeline.trial, reached)


RUNS = [("body", "gen3"), ("joystick", "gen3"), ("dual", "gen3"), ("dual", "jaco2")]


@pytest.fixture(scope="module", params=RUNS, ids=[f"{m}-{r}" for m, r in RUNS])
def run(request: pytest.FixtureRequest) -> LoopbackRun:
    mode, robot_model = request.param
    return _loopback_run(mode, robot_model, duration_s=10.0)


def test_starts_disarmed_and_still_until_the_participant_arms(run: LoopbackRun) -> None:
    arm_after_s = run.config.simulated_operator.arm_after_s
    assert arm_after_s is not None
    first_armed = assert_still_until_armed(run.states, run.recorder.commands)
    assert run.states[0].status == "disarmed" and run.states[0].stop_reason is None
    # The participant asks at arm_after_s; the request is executed at the next tick.
    assert arm_after_s <= run.states[first_armed].t <= arm_after_s + 2 * TICK_S
    assert all(s.status == "disarmed" for s in run.states[:first_armed])
    assert all(s.status == "armed" for s in run.states[first_armed:]), "a healthy run never stops"
    # Nothing moved before the arm: the measured joints are where the arm started.
    start = run.recorder.feedback[0].positions_rad
    for feedback in run.recorder.feedback[: first_armed + 1]:
        assert_allclose(feedback.positions_rad, start, atol=0.0)


def test_every_command_is_finite_and_under_the_caps(run: LoopbackRun) -> None:
    assert len(run.recorder.sent) == len(run.states)
    for (sent_s, _), state in zip(run.recorder.sent, run.states, strict=True):
        assert sent_s == state.t
    peak_linear = assert_commands_within_caps(run.recorder, run.model, run.config)
    for feedback in run.recorder.feedback:
        assert np.all(feedback.positions_rad >= run.model.lower_limits_rad)
        assert np.all(feedback.positions_rad <= run.model.upper_limits_rad)
    assert peak_linear > 0.02  # the arm was actually driven


def test_state_messages_are_consistent(run: LoopbackRun) -> None:
    first = run.states[0]
    assert_allclose(first.desired_position_in_world, first.effector_position_in_world, atol=1e-12)  # t0
    first_armed = run.first_armed
    previous: StateMessage | None = None
    for k, (state, feedback, (_, command)) in enumerate(
        zip(run.states, run.recorder.feedback, run.recorder.sent, strict=True)
    ):
        armed = k >= first_armed
        assert state.t == pytest.approx(k * TICK_S) and state.seq == k
        assert state.mode == run.config.control.mode
        assert state.status == ("armed" if armed else "disarmed")
        assert set(state.reasons) <= (REASONS_WHILE_ARMED if armed else REASONS_BEFORE_ARM), state.reasons
        assert state.stop_reason is None
        # A mode that needs the body never runs armed without a usable body pose.
        if armed and state.mode != "joystick":
            assert state.body_pose_in_world is not None and state.sources.body.state == "fresh"
        # The effector is the forward kinematics of the measured joints the pipeline read this tick.
        assert_allclose(state.joint_positions, feedback.positions_rad, atol=0.0)
        fk = run.model.effector_pose(np.array(state.joint_positions)).position
        assert_allclose(state.effector_position_in_world, fk, atol=1e-12)
        assert_allclose(state.joint_velocity_command, command, atol=0.0)
        if not armed:
            # Before the first arm there is no link yet: the desired point is the effector.
            assert_allclose(state.desired_position_in_world, state.effector_position_in_world, atol=1e-12)
            assert state.link_in_body == (0.0, 0.0, 0.0)
            assert state.joystick_velocity_in_world == (0.0, 0.0, 0.0)
        # The displayed link runs from the body to the desired point (Eqs. 4-5).
        if armed and state.body_pose_in_world is not None and state.mode != "joystick":
            body = RigidPose.from_position_quat(
                state.body_pose_in_world.position, state.body_pose_in_world.quat_xyzw
            )
            tip = body.transform_point(np.array(state.link_in_body))
            assert_allclose(tip, state.desired_position_in_world, atol=1e-9)
        if state.mode == "joystick" and previous is not None and armed:
            step = np.array(state.desired_position_in_world) - np.array(previous.desired_position_in_world)
            assert_allclose(step, np.array(state.joystick_velocity_in_world) * TICK_S, atol=1e-12)
        if state.mode == "body":
            assert_allclose(state.joystick_velocity_in_world, 0.0)
        # Targets come from the trial, in order; the trial exists from the first arm on.
        if armed:
            assert state.target is not None
            assert state.target.radius == run.config.task.tolerance_m
            assert_allclose(state.target.position_in_world, run.trial.targets_in_world[state.target.index])
        else:
            assert state.target is None
        # What is built without validation must still be a valid message on the wire.
        assert decode_state(encode_state(state)) == state
        previous = state


def test_trial_is_built_around_the_effector_at_the_first_arm_and_the_operator_reaches_targets(
    run: LoopbackRun,
) -> None:
    start = np.array(run.states[run.first_armed].effector_position_in_world)
    task = run.config.task
    assert_allclose(
        run.trial.targets_in_world, trial_targets(start, task.sphere_radius_m, task.sphere_targets)
    )
    assert run.reached[:1] == [0], "the simulated participant reaches the first target within 10 s"
    indices = [s.target.index for s in run.states if s.target is not None]
    assert indices == sorted(indices)


# Scripted inputs -----------------------------------------------------------------------------------
STANDING = RigidPose(np.array([1.4, 0.25, 0.62]), axis_angle_to_matrix([0.0, 0.0, np.pi]))
ACQUIRED_TICK = 9  # with safety.reacquire_frames 10 and a frame every tick from t = 0


def _turned(angle_rad: float) -> RigidPose:
    return RigidPose(STANDING.position, STANDING.rotation @ axis_angle_to_matrix([0.0, 0.0, angle_rad]))


def _standing_pipeline(mode: ControlMode) -> tuple[ControlPipeline, RecordingRobot]:
    config = mode_config(mode)
    return scripted_pipeline(config, ScriptedInputs(config, lambda t: STANDING))


def test_an_unarmed_pipeline_never_moves() -> None:
    """Fresh body, a pushed joystick: without an arm every command is exactly zero."""
    config = mode_config("dual")
    push = np.array([0.1, 0.0, 0.0])
    inputs = ScriptedInputs(config, lambda t: _turned(0.2 * t), lambda t: push if t > 0.1 else np.zeros(3))
    pipeline, recorder = scripted_pipeline(config, inputs)
    states = [pipeline.step(k * TICK_S) for k in range(100)]
    assert all(s.status == "disarmed" for s in states)
    assert all(not np.any(command) for command in recorder.commands)
    assert_allclose(recorder.feedback[-1].positions_rad, recorder.feedback[0].positions_rad, atol=0.0)


def test_still_body_and_resting_joystick_keep_the_arm_still() -> None:
    pipeline, recorder = _standing_pipeline("dual")
    early = pipeline.request_arm("test")
    states = [pipeline.step(0.0)]
    assert early.reply is not None and not early.reply.accepted  # no body pose acquired yet
    assert early.reply.reason == "body_acquiring" and states[0].status == "disarmed"
    states += [pipeline.step(k * TICK_S) for k in range(1, ACQUIRED_TICK + 1)]
    states.append(arm(pipeline, (ACQUIRED_TICK + 1) * TICK_S))
    states += [pipeline.step(k * TICK_S) for k in range(ACQUIRED_TICK + 2, 100)]
    assert pipeline.trial is None and all(s.target is None for s in states)
    assert_still_until_armed(states, recorder.commands)
    for state in states:
        assert_allclose(state.desired_position_in_world, states[0].effector_position_in_world, atol=1e-12)
        assert_allclose(state.joint_velocity_command, 0.0, atol=1e-9)
    assert_allclose(recorder.feedback[-1].positions_rad, recorder.feedback[0].positions_rad, atol=1e-9)


def test_body_loss_while_armed_is_a_controlled_stop_and_a_latch() -> None:
    """The body turns, is lost for 0.5 s (and turns 0.2 rad further meanwhile), and comes back.

    The loss stops the arm (ramp, then exact zero, then the robot's stop) and latches; the body must
    be re-acquired and the operator must arm again. After the re-arm the desired point starts at the
    effector (a new t0, Eq. 2) with the link re-anchored to the body as it now stands: the turn made
    while lost does not throw the point, and from there it follows the body continuously.
    """

    def body(t_s: float) -> RigidPose | None:
        if 0.5 <= t_s < 1.0:
            return None
        turn = 0.1 * min(t_s, 0.5) + (0.2 if t_s >= 1.0 else 0.0) + 0.1 * max(t_s - 1.3, 0.0)
        return _turned(turn)

    config = mode_config("body")
    inputs = ScriptedInputs(config, body)
    pipeline, recorder = scripted_pipeline(config, inputs, lag_s=0.03)
    ages = config.inputs.body_age_limits
    states = [pipeline.step(k * TICK_S) for k in range(ACQUIRED_TICK + 1)]
    states.append(arm(pipeline, len(states) * TICK_S))
    requests = {}
    for k in range(len(states), 400):
        t_s = k * TICK_S
        if k in (160, 205, 240):  # while stale, while re-acquiring, once fresh again
            requests[k] = pipeline.request_arm("test")
        states.append(pipeline.step(t_s))
    by_tick = dict(enumerate(states))

    # Tracking until the body's age passes decelerate_s; then stopping, for body_stale.
    last_frame_s = 0.5 - TICK_S
    stopping = [s for s in states if s.status == "stopping"]
    assert stopping, "the loss started a controlled stop"
    assert stopping[0].t == pytest.approx(min(s.t for s in states if s.t - last_frame_s > ages.decelerate_s))
    assert all(s.status == "armed" for s in states if s.seq > ACQUIRED_TICK and s.t < stopping[0].t)
    assert all(s.stop_reason == "body_stale" and "body_stale" in s.reasons for s in stopping)
    # The ramp: commands shrink to exactly zero; the tick that sends the zero ends the stop (its
    # state is already disarmed) and the robot's stop() comes right after that zero.
    zero_tick = stopping[-1].seq + 1
    assert recorder.stops_after_command == [zero_tick + 1], "one stop(), right after the zero"
    assert not np.any(recorder.commands[zero_tick])
    assert all(np.any(recorder.commands[s.seq]) for s in stopping), "a ramp, not a cut"
    norms = [np.abs(recorder.commands[k]).max() for k in range(stopping[0].seq - 1, zero_tick + 1)]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(norms)) and norms[0] > 0.0
    assert by_tick[zero_tick].t - stopping[0].t <= 0.3  # cap speed to standstill in <= 300 ms
    # Latched: disarmed with the reason, all zeros, until the re-arm; the desired point is held while
    # stopping, then shown at the effector (where the next arm anchors the link: no jump then).
    rearm = requests[240]
    assert rearm.reply is not None and rearm.reply.accepted
    latched = [s for s in states if zero_tick <= s.seq < 240]
    assert all(s.status == "disarmed" and s.stop_reason == "body_stale" for s in latched)
    assert all("latched:body_stale" in s.reasons for s in latched)
    assert all(not np.any(recorder.commands[s.seq]) for s in latched)
    held = by_tick[stopping[0].seq - 1].desired_position_in_world  # the last armed tick's point
    assert all(s.desired_position_in_world == held for s in stopping)
    assert all(s.desired_position_in_world == s.effector_position_in_world for s in latched)
    # Arming is refused while the body is stale and while it is being re-acquired (forgotten at the stop).
    assert inputs.body_forgets == 1 and inputs.joystick_rest_requests == 1
    for k, reason in ((160, "body_stale"), (205, "body_acquiring")):
        reply = requests[k].reply
        assert reply is not None and not reply.accepted and reply.reason == reason, (k, reply)
        assert by_tick[k].status == "disarmed"
    # After the re-arm: a new t0 at the effector, the link re-anchored to today's body pose.
    armed_again = by_tick[240]
    assert armed_again.status == "armed" and armed_again.stop_reason is None
    assert_allclose(armed_again.desired_position_in_world, armed_again.effector_position_in_world, atol=1e-12)
    body_now = _turned(0.05 + 0.2)
    link = body_now.inverse().transform_point(np.array(armed_again.effector_position_in_world))
    assert_allclose(armed_again.link_in_body, link, atol=1e-9)
    assert np.abs(recorder.commands[240]).max() < 1e-9, "no lurch at the re-arm"
    after = states[240:]
    assert all(s.status == "armed" for s in after)
    for previous, state in itertools.pairwise(after):
        assert state.body_pose_in_world is not None
        step = np.linalg.norm(
            np.subtract(state.desired_position_in_world, previous.desired_position_in_world)
        )
        assert step <= 0.1 * TICK_S * np.linalg.norm(link[:2]) + 1e-9  # the body's turn rate x the lever
        assert_allclose(state.link_in_body, link, atol=1e-9)
    assert np.linalg.norm(np.subtract(after[-1].desired_position_in_world, held)) > 1e-3  # it did move


def test_a_long_tick_is_integrated_as_max_dt() -> None:
    velocity = np.array([0.05, 0.0, -0.02])
    config = mode_config("joystick", loop={"max_dt_s": 0.05})
    inputs = ScriptedInputs(config, lambda t: None, lambda t: velocity if t > 0.0 else np.zeros(3))
    pipeline, _ = scripted_pipeline(config, inputs)
    start = np.array(arm(pipeline, 0.0).desired_position_in_world)  # first tick: dt = 0
    one = np.array(pipeline.step(TICK_S).desired_position_in_world)
    assert_allclose(one - start, velocity * TICK_S, atol=1e-12)
    late = pipeline.step(TICK_S + 2.0)  # a 2 s stall
    assert late.status == "armed"
    assert_allclose(np.array(late.desired_position_in_world) - one, velocity * 0.05, atol=1e-12)
    back_in_time = pipeline.step(1.0)  # never a negative step
    assert_allclose(back_in_time.desired_position_in_world, late.desired_position_in_world, atol=0.0)


def test_mode_switch_and_reattach_do_not_move_the_desired_point() -> None:
    velocity = {"v": np.zeros(3)}
    config = mode_config("joystick")
    inputs = ScriptedInputs(config, lambda t: STANDING, lambda t: velocity["v"])
    pipeline, _ = scripted_pipeline(config, inputs)
    for k in range(ACQUIRED_TICK + 1):  # the body is acquired (body mode will need it)
        pipeline.step(k * TICK_S)
    begin = ACQUIRED_TICK + 1
    arm(pipeline, begin * TICK_S)
    velocity["v"] = np.array([0.0, 0.1, 0.0])
    for k in range(begin + 1, begin + 41):  # the joystick takes the point 2 cm away from the effector
        pipeline.step(k * TICK_S)
    velocity["v"] = np.zeros(3)
    before = np.array(pipeline.step((begin + 41) * TICK_S).desired_position_in_world)
    for k, action in enumerate(["body", "reattach", "dual", "joystick", "body"], start=begin + 42):
        request = (
            pipeline.request_reattach() if action == "reattach" else pipeline.request_mode(action)  # type: ignore[arg-type]
        )
        state = pipeline.step(k * TICK_S)
        assert request.reply is not None and request.reply.accepted, (action, request.reply)
        assert state.status == "armed"
        if action != "reattach":
            assert state.mode == action and pipeline.mode == action
        assert_allclose(state.desired_position_in_world, before, atol=1e-12)
    # After the switch to body mode the link carries the point with the body.
    turned = _turned(0.05)
    inputs.body_script = lambda t: turned
    state = pipeline.step((begin + 47) * TICK_S)
    assert state.status == "armed"
    link = STANDING.inverse().transform_point(before)
    assert_allclose(state.desired_position_in_world, turned.transform_point(link), atol=1e-9)


def test_displays_receive_every_state() -> None:
    pipeline, _ = _standing_pipeline("dual")
    seen: list[StateMessage] = []
    pipeline.displays.append(seen.append)
    states = [pipeline.step(k * TICK_S) for k in range(5)]
    assert seen == states and pipeline.last_state == states[-1] and pipeline.tick == 5


def test_far_target_is_speed_limited_and_says_so() -> None:
    """The joystick runs the desired point sideways at 0.3 m/s (clear of singularities, joint limits
    and the workspace walls): the servo (k = 0.5 1/s) falls behind, asks for more than the 0.15 m/s
    Cartesian cap, and is held exactly at it, saying so."""
    config = mode_config("joystick")
    push = np.array([0.0, 0.3, 0.0])
    inputs = ScriptedInputs(config, lambda t: None, lambda t: push if t > 0.0 else np.zeros(3))
    pipeline, recorder = scripted_pipeline(config, inputs, lag_s=0.03)
    states = [arm(pipeline, 0.0)] + [pipeline.step(k * TICK_S) for k in range(1, 500)]
    assert all(s.status == "armed" for s in states)
    # Only the speed limits act (no singularity, joint-limit or workspace reason).
    acting = set().union(*(s.reasons for s in states))
    assert acting <= {"body_missing", "acceleration_limited"} | SPEED_REASONS, acting
    assert any(SPEED_REASONS & set(s.reasons) for s in states)
    peak_linear = assert_commands_within_caps(recorder, pipeline.model, pipeline.config)
    cap = pipeline.config.control.cartesian_speed_limit_m_s
    assert peak_linear > 0.99 * cap  # the cap is what binds
    for state, feedback, command in zip(states, recorder.feedback, recorder.commands, strict=True):
        _, jacobian = pipeline.model.effector_pose_and_jacobian(feedback.positions_rad)
        if np.linalg.norm((jacobian @ command)[:3]) > 0.999 * cap:
            assert SPEED_REASONS & set(state.reasons), (state.t, state.reasons)  # says which limit acts


# The input seam: LiveInputs ------------------------------------------------------------------------
QUAT = np.array([0.0, 0.0, np.sin(0.2), np.cos(0.2)])
POSITION = np.array([1.0, 2.0, 3.0])
FRAMES = Config().safety.reacquire_frames


class Feed:
    """Sources with samples set by the test, read through a LiveInputs (default config)."""

    def __init__(self) -> None:
        config = Config()
        self.body_source = SettableBodySource()
        self.joystick_source = SettableJoystickSource()
        self.frames_sent = 0
        self.inputs = LiveInputs(
            self.body_source,
            self.joystick_source,
            JoystickMappingConfig(gain_m_s=0.2, deadband=0.0),
            config.inputs.body_age_limits,
            config.inputs.joystick_age_limits,
            config.safety,
        )

    def read(
        self, now_s: float, body_at_s: float | None = None, deflection: FloatArray | None = None
    ) -> InputFrame:
        """A new body frame received at ``body_at_s`` and a joystick report at ``now_s`` (if given)."""
        if body_at_s is not None:
            self.frames_sent += 1
            self.body_source.sample = PoseSample(
                POSITION, QUAT, receive_time_s=body_at_s, frame_number=self.frames_sent
            )
        if deflection is not None:
            self.joystick_source.sample = JoystickSample(deflection, (True,), receive_time_s=now_s)
        return self.inputs.read(now_s)

    def acquire(self, until_s: float, count: int = FRAMES) -> list[InputFrame]:
        """``count`` consecutive body frames one tick apart, the last received at ``until_s``."""
        times = [until_s - (count - 1 - i) * TICK_S for i in range(count)]
        return [self.read(t_s, body_at_s=t_s, deflection=np.zeros(3)) for t_s in times]


def test_a_body_source_is_fresh_only_after_the_acquisition_run() -> None:
    feed = Feed()
    frames = feed.acquire(10.0)
    for frame in frames[:-1]:
        assert frame.body.state == "acquiring" and frame.reasons == ("body_acquiring",)
        assert frame.body_pose_in_world is None and frame.body_sample is None
    assert frames[-1].body.state == "fresh" and frames[-1].reasons == ()
    assert frames[-1].body_pose_in_world is not None


def test_fresh_inputs_are_used() -> None:
    feed = Feed()
    feed.acquire(9.96)  # the joystick reports rest meanwhile: its rest gate opens
    frame = feed.read(10.0, deflection=np.array([1.0, 0.0, -0.5]))
    assert frame.reasons == () and frame.t_s == 10.0 and frame.buttons == (True,)
    assert frame.body.state == "fresh" and frame.body.age_s == pytest.approx(0.04)
    assert frame.body_pose_in_world is not None and frame.body_sample is not None
    # The guard hands out its own normalised copy of the newest sample.
    assert frame.body_sample.receive_time_s == 9.96 and frame.body_sample.frame_number == FRAMES
    assert_allclose(frame.body_sample.position_in_world, POSITION, atol=0.0)
    assert_allclose(frame.body_pose_in_world.position, POSITION, atol=0.0)
    assert_allclose(frame.body_pose_in_world.rotation, quat_to_matrix(QUAT))
    assert frame.joystick.state == "fresh" and not frame.joystick.needs_rest
    assert_allclose(frame.joystick_velocity_in_world, [0.2, 0.0, -0.1])


def test_a_joystick_pushed_from_the_start_is_not_used_until_seen_at_rest() -> None:
    feed = Feed()
    pushed = feed.read(0.0, deflection=np.array([1.0, 0.0, 0.0]))
    assert pushed.joystick.needs_rest and "joystick_needs_rest" in pushed.reasons
    assert_allclose(pushed.joystick_velocity_in_world, 0.0)
    feed.read(TICK_S, deflection=np.zeros(3))
    again = feed.read(2 * TICK_S, deflection=np.array([1.0, 0.0, 0.0]))
    assert "joystick_needs_rest" not in again.reasons
    assert_allclose(again.joystick_velocity_in_world, [0.2, 0.0, 0.0])


def test_stale_or_missing_inputs_are_not_used() -> None:
    ages = Config().inputs.body_age_limits
    # Decelerating: still handed out (the controlled stop ramps on it), but named stale.
    feed = Feed()
    feed.acquire(9.8)
    decelerating = feed.read(9.8 + 0.5 * (ages.decelerate_s + ages.zero_s))
    assert decelerating.body.state == "decelerate" and "body_stale" in decelerating.reasons
    assert decelerating.body_pose_in_world is not None
    # Older than zero_s: not used.
    feed.read(9.8, deflection=np.array([1.0, 0.0, 0.0]))  # a push, then silence
    stale = feed.read(10.0)
    assert stale.body.state == "zero" and stale.body.age_s == pytest.approx(0.2)
    assert stale.body.frame_number == FRAMES
    assert stale.body_pose_in_world is None and stale.body_sample is None
    assert stale.joystick.state == "zero"
    assert_allclose(stale.joystick_velocity_in_world, 0.0)
    assert set(stale.reasons) == {"body_stale", "joystick_stale"}
    # Older than lost_s: lost.
    lost = feed.read(9.8 + ages.lost_s + 0.1)
    assert lost.body.state == "lost" and "body_lost" in lost.reasons and lost.body_pose_in_world is None
    # Never seen at all.
    missing = Feed().read(10.0)
    assert missing.reasons == ("body_missing",) and missing.body.state == "missing"
    assert missing.body_pose_in_world is None
    assert_allclose(missing.joystick_velocity_in_world, 0.0)


def test_a_stale_body_must_be_reacquired() -> None:
    feed = Feed()
    feed.acquire(9.8)
    assert feed.read(10.0).body.state == "zero"
    frames = feed.acquire(10.0 + FRAMES * TICK_S)
    assert [f.body.state for f in frames] == ["acquiring"] * (FRAMES - 1) + ["fresh"]
    feed.inputs.forget_body()  # what the pipeline does after a stop for body loss
    frame = feed.read(10.1, body_at_s=10.1)
    assert frame.body.state == "acquiring" and frame.body_pose_in_world is None


def test_a_silent_joystick_at_rest_is_not_stale() -> None:
    feed = Feed()
    feed.read(0.0, deflection=np.zeros(3))
    frame = feed.read(100.0)
    assert frame.joystick.state == "at_rest" and frame.joystick.age_s == pytest.approx(100.0)
    assert "joystick_stale" not in frame.reasons and "joystick_needs_rest" not in frame.reasons
    assert_allclose(frame.joystick_velocity_in_world, 0.0)
