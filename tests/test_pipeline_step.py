"""daemon.pipeline.ControlPipeline.step driven with explicit times.

Two set-ups:

- the loopback daemon (``daemon.runtime.Daemon`` with ``zenoh.enabled: false``: the fake robot and the
  simulated operator), with a recorder between the pipeline and the fake arm, run for 10 simulated
  seconds per mode: every command is finite and under the caps, every state message is consistent;
- a scripted input seam (anything with ``read(now_s) -> InputFrame``) for the cases a person would
  not produce on demand: a still body, a lost body, a long tick, a mode switch at a chosen instant.

The input seam itself (:class:`daemon.fusion.input_frame.LiveInputs`: freshness rules) is tested at
the end with small stand-in sources.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest
from numpy.testing import assert_allclose

from adapters.base import FloatArray, JointFeedback, JoystickSample, PoseSample, RobotDescription
from adapters.loopback.fake_robot import FakeRobot
from daemon.clock import SimulatedClock
from daemon.config.models import Config, ControlMode, JoystickMappingConfig
from daemon.fusion.input_frame import InputFrame, LiveInputs
from daemon.geometry.rotations import RigidPose, axis_angle_to_matrix, quat_to_matrix
from daemon.pipeline import ControlPipeline
from daemon.runtime import Daemon, robot_description
from daemon.servo.robot_model import RobotModel
from daemon.task.targets import trial_targets
from daemon.task.trial import Trial
from protocol.state import StateMessage, decode_state, encode_state

TICK_S = 0.005
KNOWN_REASONS = {"body_missing", "body_stale", "joystick_stale", "servo_non_finite", "speed_limited"}


class RecordingRobot:
    """Stands between the pipeline and a robot adapter and keeps what crossed the seam."""

    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot
        self.sent: list[tuple[float, FloatArray]] = []
        self.feedback: list[JointFeedback] = []

    def open(self) -> None:
        self.robot.open()

    def close(self) -> None:
        self.robot.close()

    def stop(self) -> None:
        self.robot.stop()

    def read_feedback(self, now_s: float) -> JointFeedback:
        feedback = self.robot.read_feedback(now_s)
        self.feedback.append(feedback)
        return feedback

    def send_joint_velocities(self, velocities_rad_s: FloatArray, now_s: float) -> None:
        self.sent.append((now_s, np.array(velocities_rad_s, dtype=np.float64)))
        self.robot.send_joint_velocities(velocities_rad_s, now_s)


@dataclass
class LoopbackRun:
    config: Config
    model: RobotModel
    states: list[StateMessage]
    recorder: RecordingRobot
    trial: Trial
    reached: list[int] = field(default_factory=list)


def _loopback_run(mode: ControlMode, robot_model: str, duration_s: float) -> LoopbackRun:
    config = Config.model_validate(
        {"zenoh": {"enabled": False}, "control": {"mode": mode}, "robot": {"model": robot_model}}
    )
    with Daemon(config, SimulatedClock()) as daemon:
        assert isinstance(daemon.robot, FakeRobot)
        recorder = RecordingRobot(daemon.robot)
        daemon.pipeline.robot = recorder
        reached: list[int] = []
        daemon.pipeline.on_target_reached.append(lambda result: reached.append(result.index))
        states = [daemon.pipeline.step(k * TICK_S) for k in range(round(duration_s / TICK_S))]
        assert daemon.pipeline.trial is not None
        return LoopbackRun(config, daemon.model, states, recorder, daemon.pipeline.trial, reached)


RUNS = [("body", "gen3"), ("joystick", "gen3"), ("dual", "gen3"), ("dual", "jaco2")]


@pytest.fixture(scope="module", params=RUNS, ids=[f"{m}-{r}" for m, r in RUNS])
def run(request: pytest.FixtureRequest) -> LoopbackRun:
    mode, robot_model = request.param
    return _loopback_run(mode, robot_model, duration_s=10.0)


def test_every_command_is_finite_and_under_the_caps(run: LoopbackRun) -> None:
    control = run.config.control
    joint_caps = np.minimum(run.model.velocity_limits_rad_s, control.joint_speed_limit_rad_s)
    assert len(run.recorder.sent) == len(run.states)
    peak_linear = 0.0
    for (sent_s, command), feedback, state in zip(
        run.recorder.sent, run.recorder.feedback, run.states, strict=True
    ):
        assert sent_s == state.t
        assert command.shape == (run.model.joint_count,)
        assert np.all(np.isfinite(command))
        assert np.all(np.abs(command) <= joint_caps * (1.0 + 1e-9))
        _, jacobian = run.model.effector_pose_and_jacobian(feedback.positions_rad)
        twist = jacobian @ command
        assert np.linalg.norm(twist[:3]) <= control.cartesian_speed_limit_m_s * (1.0 + 1e-9)
        assert np.linalg.norm(twist[3:]) <= control.angular_speed_limit_rad_s * (1.0 + 1e-9)
        peak_linear = max(peak_linear, float(np.linalg.norm(twist[:3])))
        assert np.all(feedback.positions_rad >= run.model.lower_limits_rad)
        assert np.all(feedback.positions_rad <= run.model.upper_limits_rad)
    assert peak_linear > 0.02  # the arm was actually driven


def test_state_messages_are_consistent(run: LoopbackRun) -> None:
    first = run.states[0]
    assert_allclose(first.desired_position_in_world, first.effector_position_in_world, atol=1e-12)  # t0
    previous: StateMessage | None = None
    for k, (state, feedback, (_, command)) in enumerate(
        zip(run.states, run.recorder.feedback, run.recorder.sent, strict=True)
    ):
        assert state.t == pytest.approx(k * TICK_S) and state.seq == k
        assert state.mode == run.config.control.mode
        assert set(state.reasons) <= KNOWN_REASONS
        assert state.status == (
            "holding" if state.body_pose_in_world is None and state.mode != "joystick" else "tracking"
        )
        # The effector is the forward kinematics of the measured joints the pipeline read this tick.
        assert_allclose(state.joint_positions, feedback.positions_rad, atol=0.0)
        fk = run.model.effector_pose(np.array(state.joint_positions)).position
        assert_allclose(state.effector_position_in_world, fk, atol=1e-12)
        assert_allclose(state.joint_velocity_command, command, atol=0.0)
        # The displayed link runs from the body to the desired point (Eqs. 4-5).
        if state.body_pose_in_world is not None and state.mode != "joystick":
            body = RigidPose.from_position_quat(
                state.body_pose_in_world.position, state.body_pose_in_world.quat_xyzw
            )
            tip = body.transform_point(np.array(state.link_in_body))
            assert_allclose(tip, state.desired_position_in_world, atol=1e-9)
        if state.mode == "joystick" and previous is not None:
            step = np.array(state.desired_position_in_world) - np.array(previous.desired_position_in_world)
            assert_allclose(step, np.array(state.joystick_velocity_in_world) * TICK_S, atol=1e-12)
        if state.mode == "body":
            assert_allclose(state.joystick_velocity_in_world, 0.0)
        # Targets come from the trial, in order.
        assert state.target is not None
        assert state.target.radius == run.config.task.tolerance_m
        assert_allclose(state.target.position_in_world, run.trial.targets_in_world[state.target.index])
        # What is built without validation must still be a valid message on the wire.
        assert decode_state(encode_state(state)) == state
        previous = state


def test_trial_is_built_around_the_start_and_the_operator_reaches_targets(run: LoopbackRun) -> None:
    start = np.array(run.states[0].effector_position_in_world)
    task = run.config.task
    assert_allclose(
        run.trial.targets_in_world, trial_targets(start, task.sphere_radius_m, task.sphere_targets)
    )
    assert run.reached[:1] == [0], "the simulated participant reaches the first target within 10 s"
    indices = [s.target.index for s in run.states if s.target is not None]
    assert indices == sorted(indices)


# Scripted inputs -----------------------------------------------------------------------------------
class ScriptedInputs:
    """The input seam, scripted: body pose and joystick velocity as functions of time."""

    def __init__(
        self,
        body: Callable[[float], RigidPose | None],
        joystick: Callable[[float], np.ndarray] = lambda t: np.zeros(3),
    ) -> None:
        self.body = body
        self.joystick = joystick

    def read(self, now_s: float) -> InputFrame:
        pose = self.body(now_s)
        reasons = () if pose is not None else ("body_missing",)
        sample = None if pose is None else PoseSample(pose.position, pose.quat_xyzw, now_s)
        return InputFrame(now_s, pose, sample, self.joystick(now_s), (), reasons)


STANDING = RigidPose(np.array([1.4, 0.25, 0.62]), axis_angle_to_matrix([0.0, 0.0, np.pi]))


def _scripted_pipeline(
    mode: ControlMode, inputs: ScriptedInputs, lag_s: float = 0.0, **loop: float
) -> tuple[ControlPipeline, RecordingRobot]:
    config = Config.model_validate(
        {"zenoh": {"enabled": False}, "control": {"mode": mode}, "task": {"enabled": False}, "loop": loop}
    )
    model = RobotModel(config.robot.model)
    description: RobotDescription = robot_description(config, model)
    recorder = RecordingRobot(FakeRobot(description, lag_s=lag_s, latency_s=0.0))
    return ControlPipeline(config, model, inputs, recorder, make_trial=None), recorder


def test_still_body_and_resting_joystick_keep_the_arm_still() -> None:
    pipeline, recorder = _scripted_pipeline("dual", ScriptedInputs(lambda t: STANDING))
    states = [pipeline.step(k * TICK_S) for k in range(100)]
    assert pipeline.trial is None and all(s.target is None for s in states)
    for state in states:
        assert_allclose(state.desired_position_in_world, states[0].effector_position_in_world, atol=1e-12)
        assert_allclose(state.joint_velocity_command, 0.0, atol=1e-9)
    assert_allclose(recorder.feedback[-1].positions_rad, recorder.feedback[0].positions_rad, atol=1e-9)


def test_body_loss_holds_the_desired_point() -> None:
    def body(t_s: float) -> RigidPose | None:
        if 0.5 <= t_s < 1.0:
            return None
        turn = 0.1 * min(t_s, 0.5) + (0.2 if t_s >= 1.0 else 0.0)  # turns, and turned further while lost
        return RigidPose(STANDING.position, STANDING.rotation @ axis_angle_to_matrix([0.0, 0.0, turn]))

    pipeline, _ = _scripted_pipeline("body", ScriptedInputs(body))
    states = [pipeline.step(k * TICK_S) for k in range(300)]
    lost = [s for s in states if 0.5 <= s.t < 1.0]
    assert all(s.status == "holding" and "body_missing" in s.reasons for s in lost)
    held = lost[0].desired_position_in_world
    assert all(s.desired_position_in_world == held for s in lost)
    back = next(s for s in states if s.t >= 1.0)
    assert back.status == "tracking"
    assert_allclose(back.desired_position_in_world, held, atol=1e-9)  # re-anchored: no jump


def test_a_long_tick_is_integrated_as_max_dt() -> None:
    velocity = np.array([0.05, 0.0, -0.02])
    pipeline, _ = _scripted_pipeline(
        "joystick", ScriptedInputs(lambda t: None, lambda t: velocity), max_dt_s=0.05
    )
    start = np.array(pipeline.step(0.0).desired_position_in_world)  # first tick: dt = 0
    one = np.array(pipeline.step(TICK_S).desired_position_in_world)
    assert_allclose(one - start, velocity * TICK_S, atol=1e-12)
    late = np.array(pipeline.step(TICK_S + 2.0).desired_position_in_world)  # a 2 s stall
    assert_allclose(late - one, velocity * 0.05, atol=1e-12)
    back_in_time = np.array(pipeline.step(1.0).desired_position_in_world)  # never a negative step
    assert_allclose(back_in_time, late, atol=0.0)


def test_mode_switch_and_reattach_do_not_move_the_desired_point() -> None:
    velocity = {"v": np.array([0.0, 0.1, 0.0])}
    pipeline, _ = _scripted_pipeline("joystick", ScriptedInputs(lambda t: STANDING, lambda t: velocity["v"]))
    for k in range(40):  # the joystick takes the point 2 cm away from the effector
        pipeline.step(k * TICK_S)
    velocity["v"] = np.zeros(3)
    before = np.array(pipeline.step(40 * TICK_S).desired_position_in_world)
    for k, action in enumerate(["body", "reattach", "dual", "joystick", "body"], start=41):
        if action == "reattach":
            pipeline.request_reattach()
        else:
            pipeline.request_mode(action)  # type: ignore[arg-type]
        state = pipeline.step(k * TICK_S)
        if action != "reattach":
            assert state.mode == action and pipeline.mode == action
        assert_allclose(state.desired_position_in_world, before, atol=1e-12)
    # After the switch to body mode the link carries the point with the body.
    turned = RigidPose(STANDING.position, STANDING.rotation @ axis_angle_to_matrix([0.0, 0.0, 0.05]))
    pipeline.inputs = ScriptedInputs(lambda t: turned)
    state = pipeline.step(50 * TICK_S)
    link = STANDING.inverse().transform_point(before)
    assert_allclose(state.desired_position_in_world, turned.transform_point(link), atol=1e-9)


def test_displays_receive_every_state() -> None:
    pipeline, _ = _scripted_pipeline("dual", ScriptedInputs(lambda t: STANDING))
    seen: list[StateMessage] = []
    pipeline.displays.append(seen.append)
    states = [pipeline.step(k * TICK_S) for k in range(5)]
    assert seen == states and pipeline.last_state == states[-1] and pipeline.tick == 5


def test_far_target_is_speed_limited_and_says_so() -> None:
    """The joystick runs the desired point up at 0.2 m/s: the servo (k = 0.5 1/s) falls behind, asks
    for more than the 0.15 m/s Cartesian cap, and is held exactly at it, saying so."""
    pipeline, recorder = _scripted_pipeline(
        "joystick", ScriptedInputs(lambda t: None, lambda t: np.array([0.0, 0.0, 0.2])), lag_s=0.03
    )
    states = [pipeline.step(k * TICK_S) for k in range(600)]
    assert any("speed_limited" in s.reasons for s in states)
    control = pipeline.config.control
    caps = np.minimum(pipeline.model.velocity_limits_rad_s, control.joint_speed_limit_rad_s)
    linear = []
    for feedback, (_, command) in zip(recorder.feedback, recorder.sent, strict=True):
        assert np.all(np.abs(command) <= caps * (1.0 + 1e-9))
        _, jacobian = pipeline.model.effector_pose_and_jacobian(feedback.positions_rad)
        linear.append(float(np.linalg.norm((jacobian @ command)[:3])))
    assert max(linear) <= control.cartesian_speed_limit_m_s * (1.0 + 1e-9)
    assert max(linear) > 0.99 * control.cartesian_speed_limit_m_s  # the cap is what binds


# The input seam: LiveInputs ------------------------------------------------------------------------
@dataclass
class StandInBody:
    sample: PoseSample | None = None

    def open(self) -> None: ...
    def close(self) -> None: ...
    def latest(self, now_s: float) -> PoseSample | None:
        return self.sample

    def health(self, now_s: float) -> str | None:
        return None


@dataclass
class StandInJoystick:
    sample: JoystickSample | None = None

    def open(self) -> None: ...
    def close(self) -> None: ...
    def latest(self, now_s: float) -> JoystickSample | None:
        return self.sample

    def health(self, now_s: float) -> str | None:
        return None


def _live(body: PoseSample | None, joystick: JoystickSample | None) -> LiveInputs:
    mapping = JoystickMappingConfig(gain_m_s=0.2, deadband=0.0)
    return LiveInputs(
        StandInBody(body), StandInJoystick(joystick), mapping, body_timeout_s=0.1, joystick_timeout_s=0.1
    )


QUAT = np.array([0.0, 0.0, np.sin(0.2), np.cos(0.2)])


def test_fresh_inputs_are_used() -> None:
    body = PoseSample(np.array([1.0, 2.0, 3.0]), QUAT, receive_time_s=9.95)
    frame = _live(body, JoystickSample(np.array([1.0, 0.0, -0.5]), (True,), 9.95)).read(10.0)
    assert frame.reasons == () and frame.t_s == 10.0 and frame.buttons == (True,)
    assert frame.body_pose_in_world is not None and frame.body_sample is body
    assert_allclose(frame.body_pose_in_world.rotation, quat_to_matrix(QUAT))
    assert_allclose(frame.joystick_velocity_in_world, [0.2, 0.0, -0.1])


def test_stale_or_missing_inputs_are_not_used() -> None:
    stale_body = PoseSample(np.zeros(3), QUAT, receive_time_s=9.8)
    stale_push = JoystickSample(np.array([1.0, 0.0, 0.0]), (), receive_time_s=9.8)
    frame = _live(stale_body, stale_push).read(10.0)
    assert frame.body_pose_in_world is None and frame.body_sample is None
    assert_allclose(frame.joystick_velocity_in_world, 0.0)
    assert set(frame.reasons) == {"body_stale", "joystick_stale"}
    missing = _live(None, None).read(10.0)
    assert missing.reasons == ("body_missing",)
    assert_allclose(missing.joystick_velocity_in_world, 0.0)


def test_a_silent_joystick_at_rest_is_not_stale() -> None:
    frame = _live(None, JoystickSample(np.zeros(3), (), receive_time_s=0.0)).read(100.0)
    assert "joystick_stale" not in frame.reasons
    assert_allclose(frame.joystick_velocity_in_world, 0.0)
