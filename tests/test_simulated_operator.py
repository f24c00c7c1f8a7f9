"""apps.participant.operator: the simulated participant is repeatable, bounded and human-paced.

Two kinds of run: the whole loopback daemon (``zenoh.enabled: false``) stepped with explicit times,
where the operator watches the real state stream; and a scripted display (state messages built
here), where the test decides exactly when a target appears, where the desired point is and which
status the daemon shows (the participant asks to arm through the command queue when it sees
``disarmed``, and only until it has been armed once).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from adapters.joystick_mapping import JoystickMappingConfig
from adapters.loopback.config import SimulatedOperatorConfig
from adapters.loopback.fake_robot import FakeRobot
from apps.participant.operator import SimulatedOperator
from apps.participant.thorax import (
    Posture,
    Stance,
    ThoraxKinematics,
    marker_pose,
    tip_jacobian,
    tip_jacobian_numeric,
)
from common.rotations import RigidPose, matrix_to_axis_angle, quat_to_matrix
from common.vocabulary import ControlMode, Status
from daemon.clock import SimulatedClock
from daemon.config.models import Config
from daemon.runtime import Daemon
from protocol.state import SourceMessage, SourcesMessage, StateMessage, TargetMessage

pytestmark = pytest.mark.slow  # simulated trials, seed against seed

TICK_S = 0.005
PIVOT_TO_MARKER_M = 0.35  # apps.participant.thorax.PIVOT_BELOW_MARKER_M: the lever of a lean


def _config(mode: ControlMode, **operator: Any) -> Config:
    return Config.model_validate(
        {"zenoh": {"enabled": False}, "control": {"mode": mode}, "simulated_operator": operator}
    )


def _body_poses(config: Config, duration_s: float) -> list[tuple[float, RigidPose]]:
    """Run the loopback daemon and collect the thorax poses it received, with their times."""
    poses = []
    with Daemon(config, SimulatedClock()) as daemon:
        for k in range(round(duration_s / TICK_S)):
            now_s = k * TICK_S
            daemon.pipeline.step(now_s)
            sample = daemon.pipeline.inputs.body.latest(now_s)  # type: ignore[attr-defined]
            if sample is not None:
                assert sample.receive_time_s == now_s
                poses.append(
                    (now_s, RigidPose.from_position_quat(sample.position_in_world, sample.quat_xyzw))
                )
    return poses


def _as_arrays(poses: list[tuple[float, RigidPose]]) -> np.ndarray:
    return np.array([np.concatenate([p.position, p.rotation.ravel()]) for _, p in poses])


@pytest.mark.parametrize("mode", ["body", "dual"])
def test_same_seed_same_run_other_seed_other_run(mode: ControlMode) -> None:
    first = _body_poses(_config(mode, seed=3), 3.0)
    second = _body_poses(_config(mode, seed=3), 3.0)
    other = _body_poses(_config(mode, seed=4), 3.0)
    assert len(first) > 500
    assert [t for t, _ in first] == [t for t, _ in second]
    np.testing.assert_array_equal(_as_arrays(first), _as_arrays(second))
    assert np.max(np.abs(_as_arrays(first) - _as_arrays(other))) > 1e-4


@pytest.mark.parametrize("mode", ["body", "dual"])
def test_body_speed_stays_under_its_limits(mode: ControlMode) -> None:
    """Each trunk rate is capped (yaw, pitch, roll at the angular limit; the step at the step limit).
    The three rotation axes are not orthogonal (pitch up to 0.5 rad), so the marker's angular speed
    is at most about 2x the cap; its linear speed at most the lever times that plus the step."""
    angular_limit, step_limit, sway_rad, sway_m = 0.15, 0.05, 0.003, 0.002
    config = _config(
        mode,
        body_angular_speed_limit_rad_s=angular_limit,
        body_step_speed_limit_m_s=step_limit,
        sway_rad=sway_rad,
        sway_m=sway_m,
    )
    poses = _body_poses(config, 6.0)
    angular, linear = [], []
    for (t0, a), (t1, b) in itertools.pairwise(poses):
        angular.append(np.linalg.norm(matrix_to_axis_angle(b.rotation @ a.rotation.T)) / (t1 - t0))
        linear.append(np.linalg.norm(b.position - a.position) / (t1 - t0))
    # Sway: two sinusoids of amplitude/2 each, at most 0.5 Hz, per degree of freedom.
    sway_rate_rad_s = 3 * 2 * (sway_rad / 2) * 2 * np.pi * 0.5
    sway_rate_m_s = 2 * (sway_m / 2) * 2 * np.pi * 0.5
    angular_bound = 2.0 * angular_limit + sway_rate_rad_s
    assert max(angular) <= angular_bound
    assert max(linear) <= PIVOT_TO_MARKER_M * angular_bound + step_limit + sway_rate_m_s
    assert max(angular) > 0.8 * angular_limit  # the participant did move, at the cap


def test_emitted_quaternions_are_unit() -> None:
    with Daemon(_config("body"), SimulatedClock()) as daemon:
        norms = []
        for k in range(800):
            now_s = k * TICK_S
            state = daemon.pipeline.step(now_s)
            if state.body_pose_in_world is not None:
                norms.append(np.linalg.norm(state.body_pose_in_world.quat_xyzw))
    assert len(norms) > 700
    assert_allclose(norms, 1.0, atol=1e-12)


# Scripted display ----------------------------------------------------------------------------------
EFFECTOR = np.array([0.45, 0.0, 0.43])


class ScriptedDisplay:
    """Shows the operator state messages with a fixed desired point and a target chosen by the test."""

    def __init__(self, operator: SimulatedOperator, mode: ControlMode) -> None:
        self.operator = operator
        self.mode = mode
        self.seq = 0
        self.t_s: float | None = None  # of the state being shown
        self.marker: RigidPose | None = None

    def show(
        self,
        t_s: float,
        target_index: int | None,
        target_in_world: np.ndarray = EFFECTOR,
        status: Status = "armed",
        stop_reason: str | None = None,
    ) -> None:
        link = np.zeros(3) if self.marker is None else self.marker.inverse().transform_point(EFFECTOR)
        fresh = SourceMessage(state="fresh", age_s=0.0, frame_number=None, dropped=0, health=None)
        target = (
            None
            if target_index is None
            else TargetMessage(index=target_index, position_in_world=tuple(target_in_world), radius=0.02)
        )
        state = StateMessage(
            t=t_s,
            seq=self.seq,
            mode=self.mode,
            status=status,
            reasons=() if stop_reason is None else (f"latched:{stop_reason}",),
            stop_reason=stop_reason,
            sources=SourcesMessage(body=fresh, joystick=fresh.model_copy(update={"state": "at_rest"})),
            condition_number=5.0,
            body_pose_in_world=None,
            link_in_body=tuple(link),
            joystick_velocity_in_world=(0.0, 0.0, 0.0),
            desired_position_in_world=tuple(EFFECTOR),
            effector_position_in_world=tuple(EFFECTOR),
            joint_positions=(0.0,) * 7,
            joint_velocity_command=(0.0,) * 7,
            target=target,
        )
        self.seq += 1
        self.t_s = t_s
        self.operator.observe(state)
        if self.marker is None:
            sample = self.operator.body_pose(t_s)
            assert sample is not None
            self.marker = RigidPose.from_position_quat(sample.position_in_world, sample.quat_xyzw)


def _still_operator(**overrides: Any) -> SimulatedOperatorConfig:
    settings: dict[str, Any] = {
        "sway_rad": 0.0,
        "sway_m": 0.0,
        "reaction_time_s": (0.3, 0.4),
        "visual_delay_s": 0.1,
    }
    settings.update(overrides)
    return SimulatedOperatorConfig(**settings)


def test_nobody_there_before_the_first_state() -> None:
    operator = SimulatedOperator(_still_operator(), JoystickMappingConfig())
    assert operator.body_pose(1.0) is None
    sample = operator.joystick(1.0)
    assert_allclose(sample.deflection, 0.0)
    assert sample.receive_time_s == 1.0


@pytest.mark.parametrize("mode", ["body", "joystick", "dual"])
def test_does_not_move_before_its_reaction_time(mode: ControlMode) -> None:
    """Target 0 sits on the desired point (nothing to do); target 1 appears at t = 1 s, 15 cm away.
    Nothing moves before 1 s + visual delay + the shortest reaction; something has moved after the
    longest one."""
    config = _still_operator()
    operator = SimulatedOperator(config, JoystickMappingConfig())
    display = ScriptedDisplay(operator, mode)
    appear_s = 1.0
    earliest_s = appear_s + config.visual_delay_s + config.reaction_time_s[0]
    latest_s = appear_s + config.visual_delay_s + config.reaction_time_s[1]
    far_target = EFFECTOR + np.array([0.0, 0.15, 0.0])

    rest_position: np.ndarray | None = None
    moved_at_s: float | None = None
    for k in range(round(2.5 / TICK_S)):
        now_s = k * TICK_S
        if now_s < appear_s:
            display.show(now_s, 0, EFFECTOR)
        else:
            display.show(now_s, 1, far_target)
        body = operator.body_pose(now_s)
        deflection = operator.joystick(now_s).deflection
        assert body is not None
        pose = np.concatenate([body.position_in_world, body.quat_xyzw, deflection])
        if rest_position is None:
            rest_position = pose
        if moved_at_s is None and np.any(pose != rest_position):
            moved_at_s = now_s
    assert moved_at_s is not None, "the operator never reacted"
    assert earliest_s - 1e-9 <= moved_at_s <= latest_s + TICK_S + 1e-9


def test_joystick_pushes_toward_the_target_through_the_learned_axes() -> None:
    """With device axes mapped (-y, +x, +z), a target in world +x must be pushed on device +y."""
    mapping = JoystickMappingConfig(axes_in_world=("-y", "+x", "+z"))
    operator = SimulatedOperator(_still_operator(reaction_time_s=(0.0, 0.0), visual_delay_s=0.0), mapping)
    display = ScriptedDisplay(operator, "joystick")
    target = EFFECTOR + np.array([0.15, 0.0, 0.0])
    for k in range(200):
        display.show(k * TICK_S, 0, target)
    deflection = operator.joystick(1.0).deflection
    assert np.all(np.abs(deflection) <= 1.0)
    assert deflection[1] > 0.9  # full push: the error (15 cm) is beyond the full-deflection error
    assert_allclose(deflection[[0, 2]], 0.0, atol=1e-9)


def test_body_mode_does_not_touch_the_joystick() -> None:
    operator = SimulatedOperator(_still_operator(reaction_time_s=(0.0, 0.0)), JoystickMappingConfig())
    display = ScriptedDisplay(operator, "body")
    for k in range(400):
        display.show(k * TICK_S, 0, EFFECTOR + np.array([0.0, 0.1, 0.05]))
        assert_allclose(operator.joystick(k * TICK_S).deflection, 0.0)
    body = operator.body_pose(2.0)
    assert body is not None and display.marker is not None
    assert np.linalg.norm(body.position_in_world - display.marker.position) > 1e-3  # the trunk moved


# Arming ----------------------------------------------------------------------------------------------
class CommandLog:
    """Stands in for the daemon's command queue entry (``submit(name, argument, origin)``): keeps
    every command with the time of the state being shown when it was submitted."""

    def __init__(self) -> None:
        self.display: ScriptedDisplay | None = None
        self.submitted: list[tuple[float, str, str | None, str]] = []

    def submit(self, name: str, argument: str | None = None, origin: str = "local") -> None:
        assert self.display is not None and self.display.t_s is not None
        self.submitted.append((self.display.t_s, name, argument, origin))


def _arming_operator(arm_after_s: float | None) -> tuple[ScriptedDisplay, CommandLog]:
    log = CommandLog()
    config = _still_operator(arm_after_s=arm_after_s)
    log.display = ScriptedDisplay(SimulatedOperator(config, JoystickMappingConfig(), log.submit), "dual")
    return log.display, log


def test_asks_to_arm_after_its_delay_and_again_while_refused() -> None:
    """Shown disarmed states from t = 0.2 s: the first request comes with the first state at or after
    0.2 s + arm_after_s, then one every 0.5 s while the daemon stays disarmed, through the queue."""
    display, log = _arming_operator(arm_after_s=0.3)
    start_s = 0.2
    for k in range(round(1.4 / TICK_S)):
        display.show(start_s + k * TICK_S, None, status="disarmed")
    times = [t_s for t_s, *_ in log.submitted]
    assert [entry[1:] for entry in log.submitted] == [("arm", None, "simulated_operator")] * 3
    assert_allclose(times, [0.5, 1.0, 1.5], atol=1e-9)


def test_stops_asking_once_armed_and_never_rearms_after_a_stop() -> None:
    display, log = _arming_operator(arm_after_s=0.3)
    t_s = 0.0
    for k in range(400):
        t_s = k * TICK_S
        if t_s < 0.31:
            display.show(t_s, None, status="disarmed")
        elif t_s < 1.0:
            display.show(t_s, 0, status="armed")
        elif t_s < 1.05:
            display.show(t_s, 0, status="stopping", stop_reason="body_stale")
        else:  # latched: re-arming is a person's explicit act, not the participant's habit
            display.show(t_s, 0, status="disarmed", stop_reason="body_stale")
    assert len(log.submitted) == 1 and log.submitted[0][1] == "arm"
    assert log.submitted[0][0] == pytest.approx(0.3)


def test_never_asks_while_stopping_or_in_fault() -> None:
    display, log = _arming_operator(arm_after_s=0.0)
    for k in range(300):
        display.show(k * TICK_S, None, status="fault" if k < 150 else "stopping", stop_reason="robot_fault:x")
    assert log.submitted == []


def test_arm_after_null_never_asks_and_the_loopback_daemon_stays_still() -> None:
    display, log = _arming_operator(arm_after_s=None)
    for k in range(300):
        display.show(k * TICK_S, None, status="disarmed")
    assert log.submitted == []
    clock = SimulatedClock()
    with Daemon(_config("dual", arm_after_s=None), clock) as daemon:
        states = []
        for k in range(round(2.0 / TICK_S)):
            states.append(daemon.pipeline.step(k * TICK_S))
            clock.advance(TICK_S)
        robot = daemon.robot
    assert all(s.status == "disarmed" and not any(s.joint_velocity_command) for s in states)
    assert all(s.target is None for s in states), "the trial starts at the first arm"
    assert isinstance(robot, FakeRobot) and not np.any(robot.active_command_rad_s)


@settings(max_examples=200, deadline=None)
@given(
    posture=st.tuples(*(st.floats(-0.6, 0.6) for _ in range(3)), st.floats(-0.2, 0.2)),
    link=st.tuples(*(st.floats(-0.8, 0.8) for _ in range(3))),
    facing_deg=st.floats(-180.0, 180.0),
)
def test_the_tip_jacobian_is_the_derivative_of_the_marker_pose(
    posture: tuple[float, float, float, float], link: tuple[float, float, float], facing_deg: float
) -> None:
    angle = np.deg2rad(facing_deg)
    stance = Stance.facing(np.array([0.1, -0.2, 1.3]), np.array([np.cos(angle), np.sin(angle), 0.9]))
    trunk = Posture(*posture)
    assert_allclose(
        tip_jacobian(stance, trunk, np.array(link)),
        tip_jacobian_numeric(stance, trunk, np.array(link)),
        atol=1e-8,
    )


@settings(max_examples=200, deadline=None)
@given(
    posture=st.tuples(*(st.floats(-1.5, 1.5) for _ in range(3)), st.floats(-0.3, 0.3)),
    facing_deg=st.floats(-180.0, 180.0),
)
def test_the_float_marker_pose_is_the_matrix_one(
    posture: tuple[float, float, float, float], facing_deg: float
) -> None:
    """The operator's per-step marker pose (plain floats, quaternions) against :func:`marker_pose`."""
    angle = np.deg2rad(facing_deg)
    stance = Stance.facing(np.array([0.1, -0.2, 1.3]), np.array([np.cos(angle), np.sin(angle), 0.9]))
    reference = marker_pose(stance, Posture(*posture))
    position, quat_xyzw = ThoraxKinematics(stance).marker(*posture)
    assert_allclose(position, reference.position, atol=1e-12)
    assert_allclose(quat_to_matrix(quat_xyzw), reference.rotation, atol=1e-12)
    assert quat_xyzw[3] >= 0.0


def test_the_participants_traits_come_from_its_config() -> None:
    """A campaign's participant is its config: the traits reach the operator the daemon builds from it
    (so a recording, which keeps the config, and a resumed session keep the same participant)."""
    from apps.participant.traits import DEFAULT_TRAITS, ParticipantTraits

    config = _config("dual", dual_body_share=0.6, learning_per_trial=0.2)
    with Daemon(config, SimulatedClock()) as daemon:
        operator = daemon.pipeline.inputs.body.operator  # type: ignore[attr-defined]
        assert operator.traits == ParticipantTraits(dual_body_share=0.6, learning_per_trial=0.2)
    with Daemon(_config("dual"), SimulatedClock()) as daemon:
        assert daemon.pipeline.inputs.body.operator.traits == DEFAULT_TRAITS  # type: ignore[attr-defined]
