"""daemon.control.robot_model: forward kinematics, Jacobians and limits of the Gen3 and Jaco 2 models.

Reference poses come from Kinova's published descriptions (shared reference ``kinova.md``); the
Jacobian is checked against finite differences of the forward kinematics (positions for the linear
rows, the rotation's log for the angular rows); the Gen3 is cross-checked against the classic DH
table of Kinova's user guide, an independent parametrisation.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from importlib import resources

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from common.rotations import matrix_to_axis_angle
from daemon.config.models import Config
from daemon.control.robot_model import MODEL_SPECS, RobotModel

MM = 1e-3

REFERENCE_POSES = [
    ("gen3", np.zeros(7), (0.0, -0.0249, 1.1874)),
    ("gen3", np.deg2rad([0.0, 15.0, 180.0, -130.0, 0.0, 55.0, 90.0]), (0.4567, 0.0014, 0.4337)),
    ("jaco2", np.array([0.0, np.pi, np.pi, 0.0, np.pi, 0.0]), (0.0098, 0.0, 1.2603)),
    ("jaco2", np.deg2rad([275.0, 167.5, 57.5, 240.0, 82.5, 75.0]), (0.1071, -0.2269, 0.4583)),
]


@pytest.mark.parametrize(("name", "angles_rad", "expected_m"), REFERENCE_POSES)
def test_forward_kinematics_matches_reference_poses(
    models: dict[str, RobotModel], name: str, angles_rad: np.ndarray, expected_m: tuple[float, ...]
) -> None:
    assert_allclose(models[name].effector_pose(angles_rad).position, expected_m, atol=MM)


@pytest.mark.parametrize(
    ("name", "nq", "nv", "continuous"),
    [
        ("gen3", 11, 7, [True, False, True, False, True, False, True]),
        ("jaco2", 9, 6, [True, False, False, True, False, True]),
    ],
)
def test_dimensions(
    models: dict[str, RobotModel], name: str, nq: int, nv: int, continuous: list[bool]
) -> None:
    """A continuous joint is a unit-circle joint in Pinocchio: two coefficients, one velocity."""
    model = models[name]
    assert model.joint_count == nv
    start = model.start_joint_positions_rad
    assert model.configuration(start).shape == (nq,)
    _, jacobian = model.effector_pose_and_jacobian(start)
    assert jacobian.shape == (6, nv)
    assert model.continuous_joints.tolist() == continuous


def _random_angles(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    lower = np.where(np.isfinite(model.lower_limits_rad), model.lower_limits_rad, -np.pi)
    upper = np.where(np.isfinite(model.upper_limits_rad), model.upper_limits_rad, np.pi)
    return rng.uniform(lower, upper)


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_jacobian_matches_finite_differences(models: dict[str, RobotModel], name: str, seed: int) -> None:
    """Rows 0-2: d(position)/dq; rows 3-5: log(R(q + h e_i) R(q - h e_i)^T) / 2h, both in the base frame."""
    model = models[name]
    angles = _random_angles(model, np.random.default_rng(seed))
    pose, jacobian = model.effector_pose_and_jacobian(angles)
    step = 1e-6
    numeric = np.zeros_like(jacobian)
    for i in range(model.joint_count):
        delta = np.zeros(model.joint_count)
        delta[i] = step
        plus, minus = model.effector_pose(angles + delta), model.effector_pose(angles - delta)
        numeric[:3, i] = (plus.position - minus.position) / (2.0 * step)
        numeric[3:, i] = matrix_to_axis_angle(plus.rotation @ minus.rotation.T) / (2.0 * step)
    assert_allclose(jacobian, numeric, atol=1e-6)
    # The Jacobian call and the plain FK agree on the pose.
    plain = model.effector_pose(angles)
    assert_allclose(pose.position, plain.position, atol=1e-12)
    assert_allclose(pose.rotation, plain.rotation, atol=1e-12)


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
def test_continuous_joints_wrap(models: dict[str, RobotModel], name: str) -> None:
    """angle and angle + 2 pi are the same configuration for a continuous joint (cos, sin in q)."""
    model = models[name]
    angles = model.start_joint_positions_rad
    reference = model.effector_pose(angles)
    for i in np.flatnonzero(model.continuous_joints):
        for turns in (1, -1, 3):
            wrapped = angles.copy()
            wrapped[i] += 2.0 * np.pi * turns
            assert_allclose(model.configuration(wrapped), model.configuration(angles), atol=1e-12)
            pose = model.effector_pose(wrapped)
            assert_allclose(pose.position, reference.position, atol=1e-12)
            assert_allclose(pose.rotation, reference.rotation, atol=1e-12)
    # Each continuous joint appears in q as a (cos, sin) pair, never as a raw angle.
    q = model.configuration(angles)
    for k, angle in zip(_circular_q_indices(model), angles[model.continuous_joints], strict=True):
        assert_allclose(q[k : k + 2], [np.cos(angle), np.sin(angle)], atol=1e-12)


def _circular_q_indices(model: RobotModel) -> list[int]:
    """Index in q of the cos coefficient of each continuous joint, from the configuration layout."""
    indices, position = [], 0
    for circular in model.continuous_joints:
        if circular:
            indices.append(position)
            position += 2
        else:
            position += 1
    return indices


def _urdf_joints(name: str) -> list[ET.Element]:
    text = resources.files("daemon.control").joinpath("models", MODEL_SPECS[name].urdf).read_text()
    return [joint for joint in ET.fromstring(text).iter("joint") if joint.get("type") != "fixed"]


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
def test_joint_limits_come_from_the_urdf(models: dict[str, RobotModel], name: str) -> None:
    model = models[name]
    joints = _urdf_joints(name)
    assert len(joints) == model.joint_count
    for i, joint in enumerate(joints):
        limit = joint.find("limit")
        assert limit is not None
        assert model.velocity_limits_rad_s[i] == pytest.approx(float(limit.get("velocity", "nan")))
        if joint.get("type") == "continuous":
            assert model.continuous_joints[i]
            assert model.lower_limits_rad[i] == -np.inf
            assert model.upper_limits_rad[i] == np.inf
        else:
            assert not model.continuous_joints[i]
            assert model.lower_limits_rad[i] == pytest.approx(float(limit.get("lower", "nan")))
            assert model.upper_limits_rad[i] == pytest.approx(float(limit.get("upper", "nan")))


def test_gen3_limits_match_the_published_table(gen3: RobotModel) -> None:
    revolute = ~gen3.continuous_joints
    assert_allclose(gen3.upper_limits_rad[revolute], [2.24, 2.57, 2.09])
    assert_allclose(gen3.lower_limits_rad[revolute], [-2.24, -2.57, -2.09])
    assert_allclose(gen3.velocity_limits_rad_s, [1.3963] * 4 + [1.2218] * 3)


def test_jaco2_limits_match_the_published_table(jaco2: RobotModel) -> None:
    revolute = ~jaco2.continuous_joints
    assert_allclose(jaco2.lower_limits_rad[revolute], [0.8203, 0.3316, 0.5236])
    assert_allclose(jaco2.upper_limits_rad[revolute], [5.4629, 5.9516, 5.7596])
    assert_allclose(jaco2.velocity_limits_rad_s, [0.6283] * 3 + [0.8378] * 3)


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
def test_start_pose_is_inside_the_limits_and_not_singular(models: dict[str, RobotModel], name: str) -> None:
    model = models[name]
    start = model.start_joint_positions_rad
    assert np.all(start > model.lower_limits_rad + 0.1)
    assert np.all(start < model.upper_limits_rad - 0.1)
    _, jacobian = model.effector_pose_and_jacobian(start)
    assert np.linalg.svd(jacobian, compute_uv=False).min() > 0.05


def _dh(alpha: float, a: float, d: float, theta: float) -> np.ndarray:
    ca, sa, ct, st_ = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [[ct, -st_ * ca, st_ * sa, a * ct], [st_, ct * ca, -ct * sa, a * st_], [0, sa, ca, d], [0, 0, 0, 1]]
    )


def _gen3_dh(q: np.ndarray) -> np.ndarray:
    """The Gen3 user guide's classic DH table (alpha, a, d, theta), base to tool."""
    pi = np.pi
    rows = [
        (pi, 0.0, 0.0, 0.0),
        (pi / 2, 0.0, -(0.1564 + 0.1284), q[0]),
        (pi / 2, 0.0, -(0.0054 + 0.0064), q[1] + pi),
        (pi / 2, 0.0, -(0.2104 + 0.2104), q[2] + pi),
        (pi / 2, 0.0, -(0.0064 + 0.0064), q[3] + pi),
        (pi / 2, 0.0, -(0.2084 + 0.1059), q[4] + pi),
        (pi / 2, 0.0, 0.0, q[5] + pi),
        (pi, 0.0, -(0.1059 + 0.0615), q[6] + pi),
    ]
    transform = np.eye(4)
    for row in rows:
        transform = transform @ _dh(*row)
    return transform


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_gen3_agrees_with_the_dh_table(gen3: RobotModel, seed: int) -> None:
    angles = _random_angles(gen3, np.random.default_rng(seed))
    transform = _gen3_dh(angles)
    pose = gen3.effector_pose(angles)
    assert_allclose(pose.position, transform[:3, 3], atol=MM)
    assert_allclose(pose.rotation, transform[:3, :3], atol=1e-9)


def test_bad_inputs_are_rejected(gen3: RobotModel) -> None:
    with pytest.raises(ValueError, match="unknown robot model"):
        RobotModel("ur5")
    with pytest.raises(ValueError, match="7 joints"):
        gen3.configuration(np.zeros(6))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_every_pose_and_jacobian_is_in_w_when_the_base_is_placed(gen3: RobotModel, seed: int) -> None:
    """``robot.base_pose_in_world``: the effector pose is T_WB times the base-frame pose, and the
    Jacobian in W gives the velocity of that W position (finite differences), not the base's."""
    rng = np.random.default_rng(seed)
    angle = float(rng.uniform(-np.pi, np.pi))
    config = Config.model_validate(
        {"robot": {"base_pose_in_world": {
            "position_m": tuple(rng.uniform(-1.0, 1.0, 3)),
            "quat_xyzw": (0.0, 0.0, float(np.sin(angle / 2)), float(np.cos(angle / 2))),
        }}}
    )  # fmt: skip
    placed = RobotModel.from_config(config.robot)
    base = placed._base_in_world
    assert base is not None
    angles = _random_angles(gen3, rng)
    pose_in_base, jacobian_in_base = gen3.effector_pose_and_jacobian(angles)
    pose, jacobian = placed.effector_pose_and_jacobian(angles)
    assert_allclose(pose.position, base.rotation @ pose_in_base.position + base.position, atol=1e-12)
    assert_allclose(pose.rotation, base.rotation @ pose_in_base.rotation, atol=1e-12)
    velocity_rad_s = rng.uniform(-1.0, 1.0, angles.size)
    step_s = 1e-7
    moved = placed.effector_pose(angles + step_s * velocity_rad_s).position
    assert_allclose((moved - pose.position) / step_s, jacobian[:3] @ velocity_rad_s, atol=1e-5)
    assert not np.allclose(jacobian[:3], jacobian_in_base[:3])


def test_an_identity_base_returns_the_kinematics_unchanged(gen3: RobotModel) -> None:
    """The default: W is the base, and the numbers are Pinocchio's own (bit for bit)."""
    placed = RobotModel.from_config(Config().robot)
    angles = gen3.start_joint_positions_rad
    pose, jacobian = placed.effector_pose_and_jacobian(angles)
    pose0, jacobian0 = gen3.effector_pose_and_jacobian(angles)
    assert np.array_equal(pose.position, pose0.position) and np.array_equal(jacobian, jacobian0)


@pytest.mark.parametrize("name", sorted(MODEL_SPECS))
def test_arm_points_reuse_the_effector_pass_only_at_the_same_joints(name: str) -> None:
    """The arm points' kinematics come from the effector's pass when it was at the same joints, and
    are computed afresh after any other call moved the model's data: always the fresh numbers."""
    model, fresh = RobotModel(name), RobotModel(name)
    frames = tuple(model.frame_id(frame) for frame in model.frame_names[-3:])
    rng = np.random.default_rng(5)
    start = model.start_joint_positions_rad
    poses = [start + rng.uniform(-0.3, 0.3, start.size) for _ in range(4)]

    def same_as_fresh(angles: np.ndarray) -> None:
        positions, jacobians = model.frame_points_and_jacobians(angles, frames)
        expected_positions, expected_jacobians = fresh.frame_points_and_jacobians(angles, frames)
        assert np.array_equal(positions, expected_positions) and np.array_equal(jacobians, expected_jacobians)
        for position, expected in zip(
            model.frame_positions(angles, frames), fresh.frame_positions(angles, frames), strict=True
        ):
            assert np.array_equal(position, expected)
        assert np.array_equal(
            np.array(fresh.frame_positions(angles, frames)),
            fresh.frame_points_and_jacobians(angles, frames)[0],
        )

    model.effector_pose_and_jacobian(poses[0])
    same_as_fresh(poses[0])  # reused
    model.effector_pose_and_jacobian(poses[0])
    model.effector_pose(poses[1])  # the placements moved to other joints, the Jacobians did not
    same_as_fresh(poses[0])
    model.effector_pose_and_jacobian(poses[2])
    same_as_fresh(poses[3])  # other joints than the pass held
    model.effector_pose_and_jacobian(poses[2])
    pin_model, pin_data = model.pinocchio_model_and_data  # whoever takes the data may move it
    pin.forwardKinematics(pin_model, pin_data, model.configuration(poses[1]))
    pin.updateFramePlacements(pin_model, pin_data)
    same_as_fresh(poses[2])
