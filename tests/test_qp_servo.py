"""The QP servo (``control.solver: qp``): the pseudo-inverse's answer when nothing binds, a typed failure
when nothing can hold, and arm points that never enter a keep-out box (alone and in a loopback run)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.safety_helpers import ScriptedInputs, arm, at_rest, control_law, mode_config, scripted_pipeline

from common.arrays import FloatArray
from common.reasons import LimitReason, clamped_target, keep_out_face, parse_reason
from daemon.config.models import DEFAULT_ARM_POINTS, Config
from daemon.control.allowed_space import Box
from daemon.control.qp_servo import Failed, QpServo, Solved
from daemon.control.resolved_rate import resolved_rate
from daemon.control.robot_model import RobotModel
from daemon.limit.output_limiter import OutputLimits
from daemon.report.state_message import KeepOutTally

TICK_S = 0.005
# Generous in tests: the verdicts must not depend on how loaded the machine is.
QP = {"time_limit_s": 0.05}


def _config(
    qp: dict[str, object] | None = None, boxes: Sequence[Mapping[str, object]] | None = None
) -> Config:
    return Config.model_validate(
        {
            "control": {"solver": "qp", "qp": {**QP, **(qp or {})}},
            "safety": {"keep_out_boxes_in_world": boxes or []},
        }
    )


def _servo(config: Config, model: RobotModel) -> QpServo:
    limits = OutputLimits.from_config(config, model)
    return QpServo.from_config(config, model, limits.servo_limits, limits.allowed_space.keep_out)


def _outside_by(point: FloatArray, box: Box, radius_m: float) -> float:
    """How far ``point`` is outside ``box`` grown by ``radius_m`` along its largest separation [m]."""
    return float(max(np.max(box.min_m - radius_m - point), np.max(point - box.max_m - radius_m)))


def _arm_point_clearance(model: RobotModel, q: FloatArray, config: Config) -> float:
    """The smallest separation of any default arm point from any configured box [m]."""
    points = DEFAULT_ARM_POINTS[model.name]
    ids = tuple(model.frame_id(point.frame) for point in points)
    positions, _ = model.frame_points_and_jacobians(q, ids)
    boxes = [Box.from_config(box) for box in config.safety.keep_out_boxes_in_world]
    return min(
        _outside_by(position, box, point.radius_m)
        for position, point in zip(positions, points, strict=True)
        for box in boxes
    )


# (a) Nothing binds: the pseudo-inverse's answer ------------------------------------------------------
@pytest.mark.parametrize("name", ["gen3", "jaco2"])
def test_with_no_constraint_active_the_qp_is_the_damped_pseudo_inverse(name: str) -> None:
    config = _config({"posture_weight": 0.0})
    model = RobotModel(name)
    limits = OutputLimits.from_config(config, model).servo_limits
    servo = _servo(config, model)
    rng = np.random.default_rng(12)
    compared = 0
    for k in range(120):
        if k % 40 == 0:
            servo.reset()  # cold starts too
        q = model.start_joint_positions_rad + rng.uniform(-0.3, 0.3, model.joint_count)
        pose, jacobian = model.effector_pose_and_jacobian(q)
        target = pose.position + rng.normal(size=3) * 0.05
        dls = resolved_rate(pose, jacobian, target, pose.rotation, 0.5, config.control.damping, limits, q)
        # The acceleration window centred on the answer: it does not bind either.
        result = servo.step(pose, jacobian, target, pose.rotation, q, dls.joint_velocities_rad_s, TICK_S)
        assert isinstance(result, Solved), result
        if result.active:
            continue  # a joint limit damper near a margin: not this test's case
        compared += 1
        np.testing.assert_allclose(
            result.joint_velocities_rad_s, dls.joint_velocities_rad_s, rtol=0, atol=1e-6
        )
    assert compared > 100


# (b) Nothing can hold: a typed failure, a zero command and a stop --------------------------------------
def _boxes_on_either_side(model: RobotModel) -> list[dict[str, list[float]]]:
    """Two boxes on either side of the effector, each reaching within 2 cm of it: inside both grown
    boxes (radius 5 cm), each row asks the point to move away from its box, which they cannot both."""
    x, y, z = model.effector_pose(model.start_joint_positions_rad).position.tolist()
    return [
        {"min_m": [x - 0.2, y - 0.2, z - 0.2], "max_m": [x - 0.02, y + 0.2, z + 0.2]},
        {"min_m": [x + 0.02, y - 0.2, z - 0.2], "max_m": [x + 0.2, y + 0.2, z + 0.2]},
    ]


def test_a_point_inside_two_opposed_grown_faces_is_a_failure_with_its_reason() -> None:
    model = RobotModel("gen3")
    boxes = _boxes_on_either_side(model)
    config = _config({"gamma": 1.0, "arm_points": [{"frame": "end_effector_link", "radius_m": 0.05}]}, boxes)
    servo = _servo(config, model)
    q = model.start_joint_positions_rad
    pose, jacobian = model.effector_pose_and_jacobian(q)
    result = servo.step(pose, jacobian, pose.position, pose.rotation, q, np.zeros(model.joint_count), TICK_S)
    assert isinstance(result, Failed), result
    assert result.reason == LimitReason.QP_INFEASIBLE  # an iterate left outside the rows at the cap
    assert parse_reason(result.reason) == (result.reason, None)  # a word of the vocabulary

    # Through the law: a zero command, the reason appended and kept for the pipeline.
    controller = control_law(config, model)
    controller.anchor(pose)
    reasons: list[str] = []
    frame = ScriptedInputs(config, lambda t: None, at_rest).read(0.0)
    _, raw = controller.step(frame, pose, jacobian, q, TICK_S, reasons)
    assert not raw.any() and result.reason in reasons and controller.failure == result.reason

    # Through the daemon's tick: the arm is accepted, its first armed tick cannot solve, and that is a
    # controlled stop with the QP's reason, latched; no motion is ever commanded.
    config = mode_config(
        "joystick",
        control={"mode": "joystick", "solver": "qp", "qp": {**QP, "gamma": 1.0,
                 "arm_points": [{"frame": "end_effector_link", "radius_m": 0.05}]}},
        safety={"keep_out_boxes_in_world": boxes},
    )  # fmt: skip
    pipeline, recorder = scripted_pipeline(config, ScriptedInputs(config, lambda t: None, at_rest))
    request = pipeline.request_arm("test")
    states = [pipeline.step(k * TICK_S) for k in range(40)]
    assert request.reply is not None and request.reply.accepted
    assert LimitReason.QP_INFEASIBLE in states[0].reasons  # the arm's own tick (at rest: stopped at once)
    assert all(s.status == "disarmed" and s.stop_reason == LimitReason.QP_INFEASIBLE for s in states)
    assert f"latched:{LimitReason.QP_INFEASIBLE}" in states[-1].reasons
    assert not np.any(recorder.commands())


def test_a_solve_longer_than_its_time_limit_is_a_failure_with_its_reason() -> None:
    """The same problem with a time cap no solve can meet (1 ns): ``qp_time_limit``, not a command
    computed too late."""
    model = RobotModel("gen3")
    boxes = _boxes_on_either_side(model)
    qp = {
        "gamma": 1.0,
        "time_limit_s": 1e-9,
        "arm_points": [{"frame": "end_effector_link", "radius_m": 0.05}],
    }
    servo = _servo(_config(qp, boxes), model)
    q = model.start_joint_positions_rad
    pose, jacobian = model.effector_pose_and_jacobian(q)
    result = servo.step(pose, jacobian, pose.position, pose.rotation, q, np.zeros(model.joint_count), TICK_S)
    assert result == Failed(LimitReason.QP_TIME_LIMIT)


def test_non_finite_inputs_are_a_failure_not_an_exception() -> None:
    model = RobotModel("gen3")
    servo = _servo(_config(), model)
    q = model.start_joint_positions_rad
    pose, jacobian = model.effector_pose_and_jacobian(q)
    jacobian[0, 0] = np.nan
    result = servo.step(pose, jacobian, pose.position, pose.rotation, q, np.zeros(model.joint_count), TICK_S)
    assert result == Failed(LimitReason.QP_FAILED)


def test_an_arm_point_frame_not_in_the_model_names_the_key_the_value_and_the_frames() -> None:
    config = _config(
        {
            "arm_points": [
                {"frame": "end_effector_link", "radius_m": 0.05},
                {"frame": "elbow", "radius_m": 0.1},
            ]
        }
    )
    with pytest.raises(ValueError, match=r"control\.qp\.arm_points\[1\]\.frame = 'elbow'.*forearm_link"):
        _servo(config, RobotModel("gen3"))
    with pytest.raises(ValueError, match="needs the robot model"):
        control_law(config, None)


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
def test_the_default_arm_points_exist_in_their_model(name: str) -> None:
    model = RobotModel(name)
    config = Config.model_validate({"control": {"solver": "qp"}, "robot": {"model": name}})
    servo = _servo(config, model)
    assert servo is not None and all(p.frame in model.frame_names for p in DEFAULT_ARM_POINTS[name])


# (c) Random targets behind a box: no arm point ever enters ----------------------------------------------
GEN3 = RobotModel("gen3")
START = GEN3.effector_pose(GEN3.start_joint_positions_rad).position
# A wall 3 cm thick in front of the effector (it points along +x), its near face 10 cm away.
WALL = {
    "min_m": [float(START[0]) + 0.10, float(START[1]) - 0.15, float(START[2]) - 0.15],
    "max_m": [float(START[0]) + 0.13, float(START[1]) + 0.15, float(START[2]) + 0.15],
}
WALL_CONFIG = _config(boxes=[WALL])
WALL_SERVO = _servo(WALL_CONFIG, GEN3)


@pytest.mark.slow  # a loopback run or many examples: out of the edit loop's tier
@settings(max_examples=12, deadline=None, derandomize=True)
@given(
    offset=st.tuples(
        st.floats(0.14, 0.25), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)
    ),  # behind the wall's far face
)
def test_random_targets_behind_a_box_never_bring_an_arm_point_inside(
    offset: tuple[float, float, float],
) -> None:
    servo, model = WALL_SERVO, GEN3
    servo.reset()
    target = START + np.array(offset)
    q = model.start_joint_positions_rad
    rotation = model.effector_pose(q).rotation
    command = np.zeros(model.joint_count)
    for _ in range(600):  # 3 s: the effector reaches the wall and slides on it
        pose, jacobian = model.effector_pose_and_jacobian(q)
        result = servo.step(pose, jacobian, target, rotation, q, command, TICK_S)
        assert isinstance(result, Solved), result
        command = result.joint_velocities_rad_s
        q = q + command * TICK_S  # the fake arm's rule
        assert _arm_point_clearance(model, q, WALL_CONFIG) > -1e-3


# (d) A loopback run with a box across the straight path ---------------------------------------------------
@pytest.mark.slow  # a loopback run or many examples: out of the edit loop's tier
def test_a_loopback_run_goes_around_a_box_across_its_path_and_reaches_the_target() -> None:
    """The joystick moves the desired point 15 cm sideways and 10 cm up, over the top of a box whose
    grown top face (the effector's 5 cm radius) the straight path of the effector crosses: the
    effector rises along the face, passes over it, and reaches the point; no arm point ever inside."""
    x, y, z = START.tolist()
    box = {"min_m": [x - 0.04, y + 0.06, z - 0.2], "max_m": [x + 0.14, y + 0.09, z + 0.008]}
    config = mode_config(
        "joystick",
        control={"mode": "joystick", "solver": "qp", "qp": QP},
        safety={"keep_out_boxes_in_world": [box]},
    )
    push = np.array([0.0, 0.15, 0.1])
    target = START + push
    inputs = ScriptedInputs(config, lambda t: None, lambda t: push if 0.0 < t <= 1.0 else np.zeros(3))
    pipeline, recorder = scripted_pipeline(config, inputs)
    states = [arm(pipeline, 0.0)] + [pipeline.step(k * TICK_S) for k in range(1, 2000)]
    assert all(s.status == "armed" for s in states), {s.stop_reason for s in states}
    clearances = [_arm_point_clearance(pipeline.model, f.positions_rad, config) for f in recorder.feedback]
    assert min(clearances) > -1e-3
    assert min(clearances) < 0.005  # the box was in the way: the effector went along its face
    final = pipeline.model.effector_pose(recorder.feedback[-1].positions_rad).position
    assert np.linalg.norm(final - target) < 0.01
    # The state tallies how often the output limiter's keep-out rule still acted behind the QP: on
    # every tick it names a keep_out:<box>:<face> reason, and on no other.
    tally = states[-1].keep_out
    assert tally is not None and tally.armed_ticks == len(states)
    acted = sum(any(reason.startswith("keep_out:") for reason in s.reasons) for s in states)
    assert tally.limiter_keep_out_ticks == acted


def test_the_tally_counts_armed_ticks_and_those_the_limiters_keep_out_rule_changed() -> None:
    tally = KeepOutTally()
    tally.count("armed", (LimitReason.ACCELERATION_LIMITED,))
    tally.count("armed", (keep_out_face(0, "x_min"), LimitReason.ACCELERATION_LIMITED))
    tally.count("stopping", (keep_out_face(0, "x_min"),))  # not the QP's command: not counted
    tally.count("armed", (clamped_target(keep_out_face(1, "z_max")),))  # the law's clamp, not the limiter
    assert (tally.armed_ticks, tally.limiter_keep_out_ticks) == (3, 1)
