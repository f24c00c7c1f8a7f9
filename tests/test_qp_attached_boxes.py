"""Keep-out boxes attached to the tracked body (``control.qp.body_boxes``): a still body's box is the
same constraint as that box fixed in W, a box that comes at the arm pushes the arm points away, the
servo refuses to move with no body pose to place the boxes, and in a loopback run no arm point is
ever inside the box where the body had it on that tick."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.safety_helpers import (
    ScriptedInputs,
    arm,
    at_rest,
    control_law,
    mode_config,
    published_clearance,
    scripted_pipeline,
)

from common.arrays import FloatArray
from common.reasons import LimitReason
from common.rotations import RigidPose
from daemon.config.models import DEFAULT_ARM_POINTS, Config
from daemon.control.allowed_space import Box
from daemon.control.qp_servo import Failed, QpServo, Solved
from daemon.control.robot_model import RobotModel
from daemon.limit.output_limiter import OutputLimits

TICK_S = 0.005
QP = {"time_limit_s": 0.05}  # generous in tests: the verdicts must not depend on the machine's load
GEN3 = RobotModel("gen3")
START = GEN3.effector_pose(GEN3.start_joint_positions_rad).position
POINTS = DEFAULT_ARM_POINTS["gen3"]
POINT_IDS = tuple(GEN3.frame_id(point.frame) for point in POINTS)
# The body faces the arm: its x axis along -x of W (a half turn about z), as a person in front of it.
FACING = np.diag([-1.0, -1.0, 1.0])
BODY_AT = START + np.array([0.94, 0.25, 0.19])  # the simulated participant's thorax (its default offset)


def _config(body_boxes: list[Box], boxes_in_world: list[Box] | None = None, **sections: object) -> Config:
    def listed(boxes: list[Box]) -> list[dict[str, list[float]]]:
        return [{"min_m": box.min_m.tolist(), "max_m": box.max_m.tolist()} for box in boxes]

    return Config.model_validate(
        {
            "control": {"solver": "qp", "qp": {**QP, "body_boxes": listed(body_boxes)}},
            "safety": {"keep_out_boxes_in_world": listed(boxes_in_world or [])},
            **sections,
        }
    )


def _servo(config: Config) -> QpServo:
    limits = OutputLimits.from_config(config, GEN3)
    return QpServo.from_config(config, GEN3, limits.servo_limits, limits.allowed_space.keep_out)


def _in_body(box_in_world: Box, body: RigidPose) -> Box:
    """The box of E_H that ``body`` places at ``box_in_world`` (its rotation a signed permutation)."""
    corners = np.array([body.inverse().transform_point(c) for c in (box_in_world.min_m, box_in_world.max_m)])
    return Box(corners.min(axis=0), corners.max(axis=0))


def _clearance(q: FloatArray, box_in_body: Box, body: RigidPose) -> float:
    """The smallest separation of a default arm point from ``box_in_body`` placed at ``body`` [m]."""
    separations = []
    positions, _ = GEN3.frame_points_and_jacobians(q, POINT_IDS)
    for position, point in zip(positions, POINTS, strict=True):
        p = body.inverse().transform_point(position)
        grown_low, grown_high = box_in_body.min_m - point.radius_m, box_in_body.max_m + point.radius_m
        separations.append(max(np.max(grown_low - p), np.max(p - grown_high)))
    return float(min(separations))


# A wall 3 cm thick in front of the effector (it points along +x), its near face 10 cm away.
WALL = Box(START + np.array([0.10, -0.15, -0.15]), START + np.array([0.13, 0.15, 0.15]))


# (a) A still body: the fixed box's constraint, and never inside ---------------------------------------
def test_a_still_body_box_is_the_fixed_box_at_its_place_and_no_arm_point_enters_it() -> None:
    body = RigidPose(BODY_AT, FACING)
    wall_in_body = _in_body(WALL, body)
    body_servo, fixed_servo = _servo(_config([wall_in_body])), _servo(_config([], [WALL]))
    target = START + np.array([0.2, 0.05, 0.03])  # behind the wall
    q = GEN3.start_joint_positions_rad
    rotation = GEN3.effector_pose(q).rotation
    command = np.zeros(GEN3.joint_count)
    active_ticks = 0
    for _ in range(400):  # 2 s: the effector reaches the wall and slides on it
        pose, jacobian = GEN3.effector_pose_and_jacobian(q)
        moved = body_servo.step(pose, jacobian, target, rotation, q, command, TICK_S, body)
        fixed = fixed_servo.step(pose, jacobian, target, rotation, q, command, TICK_S)
        assert isinstance(moved, Solved) and isinstance(fixed, Solved), (moved, fixed)
        np.testing.assert_allclose(
            moved.joint_velocities_rad_s, fixed.joint_velocities_rad_s, rtol=0, atol=1e-9
        )
        # The same constraints bind (a box face is named in E_H for the one, in W for the other).
        assert [name.split(":")[:3] for name in moved.active] == [
            name.replace("keep_out:", "body_box:").split(":")[:3] for name in fixed.active
        ]
        active_ticks += any(name.startswith("body_box:") for name in moved.active)
        command = moved.joint_velocities_rad_s
        q = q + command * TICK_S  # the fake arm's rule
        assert _clearance(q, wall_in_body, body) > -1e-3
    assert active_ticks > 50  # the wall was in the way


# (b) A body coming at the arm: the arm points move away ----------------------------------------------
def _run_moving_body(
    velocity_m_s: FloatArray, yaw_rate_rad_s: float, ticks: int, sample_every: int = 1
) -> tuple[list[float], FloatArray, FloatArray, list[FloatArray]]:
    """A box 10 cm in front of the effector, its body moving at ``velocity_m_s`` in W and turning at
    ``yaw_rate_rad_s`` about its own z, the servo holding the effector at its start, the body's pose
    sampled every ``sample_every`` ticks (held between, as a slower tracker's is); the clearance on
    every tick against the box where it really is then, the effector's first and last positions, and
    the commands."""
    start_body = RigidPose(BODY_AT, FACING)
    box = _in_body(WALL, start_body)
    servo = _servo(_config([box]))
    q = GEN3.start_joint_positions_rad
    effector = GEN3.effector_pose(q)
    command = np.zeros(GEN3.joint_count)

    def body_at(k: int) -> RigidPose:
        yaw = yaw_rate_rad_s * k * TICK_S
        turn = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        return RigidPose(BODY_AT + velocity_m_s * k * TICK_S, FACING @ turn)

    clearances, commands = [], []
    for k in range(ticks):
        pose, jacobian = GEN3.effector_pose_and_jacobian(q)
        sampled = body_at(k - k % sample_every)
        result = servo.step(pose, jacobian, effector.position, effector.rotation, q, command, TICK_S, sampled)
        assert isinstance(result, Solved), (k, result)
        command = result.joint_velocities_rad_s
        commands.append(command)
        q = q + command * TICK_S
        clearances.append(_clearance(q, box, body_at(k + 1)))  # where the box is when the arm is there
    return clearances, effector.position, GEN3.effector_pose(q).position, commands


@pytest.mark.slow  # a loopback run or many examples: out of the edit loop's tier
def test_a_box_coming_at_the_effector_pushes_every_arm_point_away() -> None:
    # 3 cm/s toward the arm for 4 s: the box's grown face, 5 cm away at the start, sweeps 12 cm.
    clearances, first, last, _ = _run_moving_body(np.array([-0.03, 0.0, 0.0]), 0.0, 800)
    assert min(clearances) >= -1e-3
    assert first[0] - last[0] > 0.05  # the effector gave way along -x
    assert min(clearances) < 0.005  # and the box did reach it


@pytest.mark.slow  # two loopback runs
def test_a_tracker_slower_than_the_loop_moves_the_box_smoothly_and_never_into_the_arm() -> None:
    """The same box coming at the arm, its body sampled every third tick (a 67 Hz tracker at 200 Hz):
    the box's motion is taken between distinct poses (three ticks apart) and held between them, so
    the arm gives way about as far as with a pose every tick, and never lets the box, where it really
    is (up to two ticks ahead of its last sample), inside."""
    velocity = np.array([-0.03, 0.0, 0.0])
    every_tick = _run_moving_body(velocity, 0.0, 600)
    every_third = _run_moving_body(velocity, 0.0, 600, sample_every=3)
    assert min(every_third[0]) >= -1e-3
    gave_way = every_third[1][0] - every_third[2][0], every_tick[1][0] - every_tick[2][0]
    assert gave_way[0] > 0.03 and abs(gave_way[0] - gave_way[1]) < 0.005


@pytest.mark.slow  # a loopback run or many examples: out of the edit loop's tier
@settings(max_examples=8, deadline=None, derandomize=True)
@given(
    velocity=st.tuples(st.floats(-0.04, 0.0), st.floats(-0.02, 0.02), st.floats(-0.02, 0.02)),
    yaw_rate=st.floats(-0.1, 0.1),
)
def test_random_body_motions_never_bring_an_arm_point_inside(
    velocity: tuple[float, float, float], yaw_rate: float
) -> None:
    clearances, _, _, _ = _run_moving_body(np.array(velocity), yaw_rate, 500)
    assert min(clearances) >= -1e-3


# (c) No body pose to place the boxes: a typed failure, and a stop -----------------------------------
def test_with_body_boxes_and_no_body_pose_seen_the_servo_fails_body_box_unplaced() -> None:
    body = RigidPose(BODY_AT, FACING)
    config = _config([_in_body(WALL, body)])
    servo = _servo(config)
    q = GEN3.start_joint_positions_rad
    pose, jacobian = GEN3.effector_pose_and_jacobian(q)
    zero = np.zeros(GEN3.joint_count)

    def step(body_pose: RigidPose | None) -> Solved | Failed:
        return servo.step(pose, jacobian, pose.position, pose.rotation, q, zero, TICK_S, body_pose)

    assert step(None) == Failed(LimitReason.BODY_BOX_UNPLACED)
    assert isinstance(step(body), Solved)
    assert isinstance(step(None), Solved)  # the last pose seen places them
    servo.reset()  # an arm: the person may have moved since
    assert step(None) == Failed(LimitReason.BODY_BOX_UNPLACED)
    # No body boxes: no body pose needed.
    assert isinstance(
        _servo(_config([])).step(pose, jacobian, pose.position, pose.rotation, q, zero, TICK_S), Solved
    )

    controller = control_law(config, GEN3)
    controller.anchor(pose)
    reasons: list[str] = []
    frame = ScriptedInputs(config, lambda t: None, at_rest).read(0.0)
    _, raw = controller.step(frame, pose, jacobian, q, TICK_S, reasons)
    assert not raw.any()
    assert controller.failure == LimitReason.BODY_BOX_UNPLACED and LimitReason.BODY_BOX_UNPLACED in reasons


def _joystick_body_box_config() -> Config:
    box = _in_body(WALL, RigidPose(BODY_AT, FACING))
    return mode_config(
        "joystick",
        control={"mode": "joystick", "solver": "qp", "qp": {**QP, "body_boxes": [
            {"min_m": box.min_m.tolist(), "max_m": box.max_m.tolist()}
        ]}},
    )  # fmt: skip


def test_with_body_boxes_joystick_mode_refuses_to_arm_without_the_body() -> None:
    """The body places the boxes, so it is an input of joystick mode too: no body, no arm."""
    config = _joystick_body_box_config()
    pipeline, recorder = scripted_pipeline(config, ScriptedInputs(config, lambda t: None, at_rest))
    request = pipeline.request_arm("test")
    states = [pipeline.step(k * TICK_S) for k in range(100)]
    assert request.reply is not None and not request.reply.accepted
    assert request.reply.reason is not None and request.reply.reason.startswith("body_"), request.reply
    assert all(s.status == "disarmed" for s in states)
    assert not np.any(recorder.commands())


def test_with_body_boxes_a_body_lost_while_armed_in_joystick_mode_stops_the_arm() -> None:
    """As in body mode: a body gone stale starts a controlled stop (its reason, body_stale), and the
    boxes are never left where the person was while the arm goes on moving."""
    config = _joystick_body_box_config()
    push = np.array([0.0, 0.1, 0.0])

    def body(t_s: float) -> RigidPose | None:
        return RigidPose(BODY_AT, FACING) if t_s < 0.5 else None  # the tracking ends at 0.5 s

    inputs = ScriptedInputs(config, body, lambda t: push if t > 0.1 else np.zeros(3))
    pipeline, _ = scripted_pipeline(config, inputs)
    for k in range(10):  # the body's guard acquires it first
        pipeline.step(k * TICK_S)
    states = [arm(pipeline, 10 * TICK_S)] + [pipeline.step(k * TICK_S) for k in range(11, 400)]
    moving = [s for s in states if s.t < 0.5]
    assert all(s.status == "armed" for s in moving) and np.any(moving[-1].joint_velocity_command)
    stopped = next(s for s in states if s.status != "armed")
    assert stopped.stop_reason == "body_stale" and 0.5 < stopped.t < 0.5 + 0.1  # its decelerate_s
    assert states[-1].status == "disarmed" and not np.any(states[-1].joint_velocity_command)


# (d) A loopback run: never inside the box where the body had it on that tick ---------------------------
@pytest.mark.slow  # a loopback run or many examples: out of the edit loop's tier
@pytest.mark.parametrize("sway_m", [0.0, 0.02])
def test_a_loopback_run_keeps_every_arm_point_out_of_the_swaying_body_box(sway_m: float) -> None:
    """The joystick moves the desired point 15 cm sideways and 10 cm up, over the top of a box in front
    of the participant's thorax that sways with it (up and down, ``sway_m`` at 0.5 Hz: its top face
    rises under the effector as it passes):
    on every tick of the state stream each arm point is outside the box where that tick's body pose
    places it, and the effector reaches the point."""
    x, y, z = START.tolist()
    still = RigidPose(BODY_AT, FACING)
    box_in_world = Box(np.array([x - 0.04, y + 0.06, z - 0.2]), np.array([x + 0.14, y + 0.09, z + 0.008]))
    box = _in_body(box_in_world, still)
    config = mode_config(
        "joystick",
        control={"mode": "joystick", "solver": "qp", "qp": {**QP, "body_boxes": [
            {"min_m": box.min_m.tolist(), "max_m": box.max_m.tolist()}
        ]}},
    )  # fmt: skip
    push = np.array([0.0, 0.15, 0.1])
    target = START + push

    def body(t_s: float) -> RigidPose:
        return RigidPose(BODY_AT + np.array([0.0, 0.0, sway_m * np.sin(np.pi * t_s)]), FACING)

    inputs = ScriptedInputs(config, body, lambda t: push if 0.1 < t <= 1.1 else np.zeros(3))
    pipeline, _ = scripted_pipeline(config, inputs)
    # The body is acquired first (its guard's run of frames); then the arm.
    before = [pipeline.step(k * TICK_S) for k in range(10)]
    assert before[-1].body_pose_in_world is not None
    states = [arm(pipeline, 10 * TICK_S)] + [pipeline.step(k * TICK_S) for k in range(11, 2000)]
    assert all(s.status == "armed" for s in states), {s.stop_reason for s in states}
    clearances = []
    for state in states:
        shown = state.body_pose_in_world
        assert shown is not None
        at = RigidPose.from_position_quat(shown.position, shown.quat_xyzw)
        clearances.append(_clearance(np.array(state.joint_positions), box, at))
        # The state stream shows the same: the box where this tick's body pose places it, every arm
        # point at this tick's joints, and none of them inside.
        assert state.keep_out is not None
        (shown_box,) = state.keep_out.boxes
        assert shown_box.kind == "body" and shown_box.index == 0
        np.testing.assert_allclose(
            shown_box.center_in_world, at.transform_point((box.min_m + box.max_m) / 2), atol=1e-12
        )
        assert len(state.keep_out.arm_points) == 3
        assert published_clearance(state) > -1e-3
    assert min(clearances) > -1e-3
    assert min(clearances) < 0.005  # the box was in the way: the effector went along its face
    final = GEN3.effector_pose(np.array(states[-1].joint_positions)).position
    assert np.linalg.norm(final - target) < 0.01
