"""daemon.control.resolved_rate: convergence, speed caps, joint-limit clamping, the pseudo-inverse.

Convergence is checked the way the paper states it ("a null permanent error"): a still target, the
kinematic model integrated exactly (q += qdot dt), from each model's start pose to every point of
the trial sphere (15 cm around the start), with the pipeline's default caps and gain.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from common.rotations import RigidPose, axis_angle_to_matrix, matrix_to_axis_angle
from daemon.config.models import ControlConfig
from daemon.control.resolved_rate import (
    ServoLimits,
    clamp_at_joint_limits,
    damped_least_squares,
    limit_scale,
    pose_error_twist,
    resolved_rate,
)
from daemon.control.robot_model import RobotModel
from daemon.task.targets import trial_targets

LimitsFactory = Callable[..., ServoLimits]
SPHERE_POINTS = range(15)


def _servo_to(
    model: RobotModel, limits: ServoLimits, target_in_world: np.ndarray, duration_s: float, dt_s: float
) -> tuple[np.ndarray, RigidPose, float]:
    """Integrate the kinematic model exactly under the servo.

    Returns:
        Final angles, final pose, and the smallest distance to a joint limit on the way [rad].
    """
    control = ControlConfig()
    angles = model.start_joint_positions_rad
    hold_rotation = model.effector_pose(angles).rotation
    worst_margin = np.inf
    for _ in range(round(duration_s / dt_s)):
        pose, jacobian = model.effector_pose_and_jacobian(angles)
        output = resolved_rate(
            pose,
            jacobian,
            target_in_world,
            hold_rotation,
            control.gain_per_s,
            control.damping,
            limits,
            angles,
        )
        angles = angles + output.joint_velocities_rad_s * dt_s
        worst_margin = min(
            worst_margin,
            float(np.min(angles - model.lower_limits_rad)),
            float(np.min(model.upper_limits_rad - angles)),
        )
    return angles, model.effector_pose(angles), worst_margin


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
@pytest.mark.parametrize("point", SPHERE_POINTS)
def test_null_steady_state_error_on_the_whole_trial_sphere(
    models: dict[str, RobotModel], servo_limits: LimitsFactory, name: str, point: int
) -> None:
    """Every sphere target is reachable from the start pose with the orientation held, and the
    error goes to zero (k = 0.5 1/s: e^-10 of 15 cm after 20 s)."""
    model = models[name]
    start = model.effector_pose(model.start_joint_positions_rad)
    target = trial_targets(start.position, 0.15, 15)[2 * point]
    assert np.linalg.norm(target - start.position) == pytest.approx(0.15)
    _, pose, worst_margin = _servo_to(model, servo_limits(model), target, duration_s=20.0, dt_s=0.05)
    assert np.linalg.norm(pose.position - target) < 1e-4
    assert np.linalg.norm(matrix_to_axis_angle(start.rotation @ pose.rotation.T)) < 1e-4
    assert worst_margin > 0.0  # never past a joint limit on the way


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
def test_still_target_at_the_effector_gives_no_motion(
    models: dict[str, RobotModel], servo_limits: LimitsFactory, name: str
) -> None:
    model = models[name]
    angles = model.start_joint_positions_rad
    pose, jacobian = model.effector_pose_and_jacobian(angles)
    output = resolved_rate(
        pose, jacobian, pose.position, pose.rotation, 0.5, 0.02, servo_limits(model), angles
    )
    assert_allclose(output.joint_velocities_rad_s, 0.0, atol=1e-12)
    assert output.scale == 1.0


# Caps ----------------------------------------------------------------------------------------------
def _angles_inside(model: RobotModel, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
    lower = np.where(np.isfinite(model.lower_limits_rad), model.lower_limits_rad + margin, -np.pi)
    upper = np.where(np.isfinite(model.upper_limits_rad), model.upper_limits_rad - margin, np.pi)
    return rng.uniform(lower, upper)


@settings(max_examples=150, deadline=None)
@given(
    name=st.sampled_from(["gen3", "jaco2"]),
    seed=st.integers(0, 2**32 - 1),
    distance_m=st.floats(0.0, 1.0),
    turn_rad=st.floats(0.0, 3.0),
    gain_per_s=st.floats(0.1, 5.0),
    damping=st.floats(0.0, 0.2),
    joint_cap_rad_s=st.floats(0.05, 1.4),
    linear_cap_m_s=st.floats(0.01, 0.5),
    angular_cap_rad_s=st.floats(0.05, 1.74),
    with_positions=st.booleans(),
)
@pytest.mark.slow
def test_speed_caps_always_hold(
    models: dict[str, RobotModel],
    name: str,
    seed: int,
    distance_m: float,
    turn_rad: float,
    gain_per_s: float,
    damping: float,
    joint_cap_rad_s: float,
    linear_cap_m_s: float,
    angular_cap_rad_s: float,
    with_positions: bool,
) -> None:
    model = models[name]
    rng = np.random.default_rng(seed)
    angles = _angles_inside(model, rng)
    pose, jacobian = model.effector_pose_and_jacobian(angles)
    direction = rng.normal(size=3)
    target = pose.position + distance_m * direction / np.linalg.norm(direction)
    axis = rng.normal(size=3)
    target_rotation = axis_angle_to_matrix(turn_rad * axis / np.linalg.norm(axis)) @ pose.rotation
    limits = ServoLimits(
        np.minimum(model.velocity_limits_rad_s, joint_cap_rad_s),
        linear_cap_m_s,
        angular_cap_rad_s,
        model.lower_limits_rad,
        model.upper_limits_rad,
        0.1,
    )
    if damping == 0.0 and np.linalg.svd(jacobian, compute_uv=False).min() < 1e-6:
        return  # an undamped pseudo-inverse at a singularity is not a configuration the daemon uses
    output = resolved_rate(
        pose,
        jacobian,
        target,
        target_rotation,
        gain_per_s,
        damping,
        limits,
        angles if with_positions else None,
    )
    velocities = output.joint_velocities_rad_s
    assert np.all(np.isfinite(velocities))
    assert 0.0 < output.scale <= 1.0
    assert np.all(np.abs(velocities) <= limits.joint_speed_rad_s * (1.0 + 1e-9))
    twist = jacobian @ velocities
    assert np.linalg.norm(twist[:3]) <= linear_cap_m_s * (1.0 + 1e-9)
    assert np.linalg.norm(twist[3:]) <= angular_cap_rad_s * (1.0 + 1e-9)


def test_limit_scale_is_one_under_the_caps_and_exact_over_them(
    gen3: RobotModel, servo_limits: LimitsFactory
) -> None:
    limits = servo_limits(gen3)
    angles = gen3.start_joint_positions_rad
    _, jacobian = gen3.effector_pose_and_jacobian(angles)
    slow = np.full(7, 1e-4)
    assert limit_scale(slow, jacobian, limits) == 1.0
    fast = np.zeros(7)
    fast[0] = 2.0 * limits.joint_speed_rad_s[0]
    scale = limit_scale(fast, jacobian, limits)
    # The first joint alone moves the effector; whichever cap binds is met with equality.
    worst = max(
        abs(fast[0]) / limits.joint_speed_rad_s[0],
        np.linalg.norm((jacobian @ fast)[:3]) / limits.linear_speed_m_s,
        np.linalg.norm((jacobian @ fast)[3:]) / limits.angular_speed_rad_s,
    )
    assert scale == pytest.approx(1.0 / worst)


# Joint-limit clamping ----------------------------------------------------------------------------
@settings(max_examples=150, deadline=None)
@given(
    name=st.sampled_from(["gen3", "jaco2"]),
    seed=st.integers(0, 2**32 - 1),
    margin_rad=st.floats(0.05, 0.5),
    damping=st.floats(0.001, 0.2),
    near_fraction=st.floats(0.2, 1.0),
)
@pytest.mark.slow
def test_clamping_never_moves_a_joint_deeper_into_its_margin(
    models: dict[str, RobotModel],
    name: str,
    seed: int,
    margin_rad: float,
    damping: float,
    near_fraction: float,
) -> None:
    model = models[name]
    rng = np.random.default_rng(seed)
    angles = _angles_inside(model, rng)
    # Put a random subset of the limited joints inside their margin, at either end.
    limited = np.flatnonzero(~model.continuous_joints)
    for i in limited[rng.random(limited.size) < near_fraction]:
        depth = rng.uniform(0.0, margin_rad)
        angles[i] = (
            model.lower_limits_rad[i] + depth if rng.random() < 0.5 else model.upper_limits_rad[i] - depth
        )
    _, jacobian = model.effector_pose_and_jacobian(angles)
    twist = rng.normal(size=6) * np.array([0.1, 0.1, 0.1, 0.3, 0.3, 0.3])
    velocities = clamp_at_joint_limits(
        jacobian, twist, damping, angles, model.lower_limits_rad, model.upper_limits_rad, margin_rad
    )
    near_lower = angles <= model.lower_limits_rad + margin_rad
    near_upper = angles >= model.upper_limits_rad - margin_rad
    assert np.all(velocities[near_lower] >= 0.0)
    assert np.all(velocities[near_upper] <= 0.0)
    assert np.all(np.isfinite(velocities))


def test_clamping_lets_a_joint_leave_its_limit_and_the_others_take_over(gen3: RobotModel) -> None:
    """joint_4 (index 3) at its lower margin: motion away is allowed, motion toward is handed to the
    other joints, which still produce the asked twist (the Gen3 is redundant)."""
    angles = gen3.start_joint_positions_rad
    angles[3] = gen3.lower_limits_rad[3] + 0.02
    _, jacobian = gen3.effector_pose_and_jacobian(angles)
    lower, upper = gen3.lower_limits_rad, gen3.upper_limits_rad
    column = jacobian[:, 3]
    for sign in (1.0, -1.0):  # twist that moving joint_4 up (+) or down (-) alone would produce
        twist = sign * 0.01 * column
        free = damped_least_squares(jacobian, twist, 1e-6)
        clamped = clamp_at_joint_limits(jacobian, twist, 1e-6, angles, lower, upper, 0.1)
        if sign > 0:
            assert free[3] > 0.0
            assert_allclose(clamped, free)  # moving away from the limit is untouched
        else:
            assert free[3] < 0.0 and clamped[3] == 0.0
            assert_allclose(jacobian @ clamped, twist, atol=1e-6)


# The pseudo-inverse ---------------------------------------------------------------------------------
@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(name=st.sampled_from(["gen3", "jaco2"]), seed=st.integers(0, 2**32 - 1))
def test_undamped_least_squares_is_the_pseudo_inverse(
    models: dict[str, RobotModel], name: str, seed: int
) -> None:
    model = models[name]
    rng = np.random.default_rng(seed)
    _, jacobian = model.effector_pose_and_jacobian(_angles_inside(model, rng))
    if np.linalg.svd(jacobian, compute_uv=False).min() < 1e-3:
        return  # full rank only
    twist = rng.normal(size=6)
    velocities = damped_least_squares(jacobian, twist, 0.0)
    assert_allclose(velocities, np.linalg.pinv(jacobian) @ twist, rtol=1e-7, atol=1e-9)
    assert_allclose(jacobian @ velocities, twist, atol=1e-9)  # full row rank: the twist is met exactly


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), damping=st.floats(0.01, 1.0))
def test_damping_shrinks_the_solution(seed: int, damping: float) -> None:
    rng = np.random.default_rng(seed)
    jacobian, twist = rng.normal(size=(6, 7)), rng.normal(size=6)
    plain = damped_least_squares(jacobian, twist, 0.0)
    damped = damped_least_squares(jacobian, twist, damping)
    assert np.linalg.norm(damped) < np.linalg.norm(plain)
    assert_allclose(damped_least_squares(jacobian, twist, 1e-9), plain, atol=1e-6)


# The error twist -------------------------------------------------------------------------------------
def test_pose_error_twist_known_values() -> None:
    pose = RigidPose(np.array([0.1, 0.2, 0.3]), np.eye(3))
    desired_rotation = axis_angle_to_matrix([0.0, 0.0, 0.4])
    twist = pose_error_twist(pose, np.array([0.2, 0.2, 0.1]), desired_rotation, 0.5)
    assert_allclose(twist, [0.05, 0.0, -0.1, 0.0, 0.0, 0.2], atol=1e-12)


def test_resolved_rate_without_positions_is_the_plain_damped_solution(
    gen3: RobotModel, servo_limits: LimitsFactory
) -> None:
    angles = gen3.start_joint_positions_rad
    pose, jacobian = gen3.effector_pose_and_jacobian(angles)
    target = pose.position + np.array([0.001, 0.0, 0.0])
    output = resolved_rate(pose, jacobian, target, pose.rotation, 0.5, 0.02, servo_limits(gen3))
    assert output.scale == 1.0
    expected = damped_least_squares(jacobian, output.twist_in_world, 0.02)
    assert_allclose(output.joint_velocities_rad_s, expected)
    assert_allclose(output.twist_in_world, [0.0005, 0, 0, 0, 0, 0], atol=1e-12)
