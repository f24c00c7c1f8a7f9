"""daemon.limit.singularity and daemon.limit.workspace: each rule alone, then through the whole limiter
with the real models (a servo pushing at full speed into a workspace face and into a keep-out box, and out
of one)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from daemon.config.models import Config
from daemon.config.safety import BoxConfig
from daemon.control.allowed_space import Box, clamp_point_to_allowed
from daemon.control.resolved_rate import damped_least_squares
from daemon.control.robot_model import RobotModel
from daemon.limit.output_limiter import OutputLimits, limit_command
from daemon.limit.singularity import condition_number, limit_singularity, singularity_scale
from daemon.limit.workspace import boundaries_near, limit_boundaries

DT_S = 0.005
UNIT = Box(np.zeros(3), np.ones(3))
NO_LOCK = np.zeros(3, dtype=bool)


# Singularity ----------------------------------------------------------------------------------------


def test_condition_number_matches_numpy_and_is_infinite_when_singular() -> None:
    jacobian = np.random.default_rng(1).normal(size=(6, 7))
    assert condition_number(jacobian) == pytest.approx(np.linalg.cond(jacobian))
    singular = jacobian.copy()
    singular[5] = 0.0
    assert condition_number(singular) == math.inf
    singular[0, 0] = np.nan
    assert condition_number(singular) == math.inf


@pytest.mark.parametrize(
    ("condition", "expected"),
    [(10.0, 1.0), (17.0, 1.0), (23.5, 0.5), (30.0, 0.0), (1e9, 0.0), (math.nan, 0.0)],
)
def test_scale_is_one_then_linear_then_zero(condition: float, expected: float) -> None:
    assert singularity_scale(condition, 17.0, 30.0) == pytest.approx(expected)


def _never_called(_: np.ndarray) -> np.ndarray:
    raise AssertionError("the probe should have been skipped")


def test_the_probe_is_skipped_for_a_zero_target_and_a_good_condition() -> None:
    target = np.full(6, 0.1)
    assert limit_singularity(target, np.zeros(6), 12.0, _never_called, 17.0, 30.0, 2.0).scale == 1.0
    assert limit_singularity(np.zeros(6), np.zeros(6), 25.0, _never_called, 17.0, 30.0, 2.0).scale == 1.0


def test_moving_toward_scales_and_halts_and_leaving_gets_wider_thresholds() -> None:
    target = np.full(6, 0.1)
    worse = lambda q: np.diag([1.0, 1.0, 1.0, 1.0, 1.0, 1.0 / 40.0])  # noqa: E731
    better = lambda q: np.eye(6)  # noqa: E731
    toward = limit_singularity(target, np.zeros(6), 23.5, worse, 17.0, 30.0, 2.0)
    assert not toward.leaving
    assert toward.scale == pytest.approx(0.5) and toward.reasons == ("singularity_scaled",)
    assert_allclose(toward.joint_velocities_rad_s, target * 0.5)
    halted = limit_singularity(target, np.zeros(6), 31.0, worse, 17.0, 30.0, 2.0)
    assert halted.reasons == ("singularity_halt",) and not halted.joint_velocities_rad_s.any()
    leaving = limit_singularity(target, np.zeros(6), 31.0, better, 17.0, 30.0, 2.0)
    assert leaving.leaving and leaving.scale == 1.0 and leaving.reasons == ()
    deep = limit_singularity(target, np.zeros(6), 47.0, better, 17.0, 30.0, 2.0)  # 34 < 47 < 60
    assert deep.scale == pytest.approx((60.0 - 47.0) / 26.0)
    broken = limit_singularity(target, np.zeros(6), 25.0, lambda q: np.full((6, 6), np.nan), 17.0, 30.0, 2.0)
    assert not broken.leaving and broken.scale < 1.0  # a broken probe counts as approaching


def test_the_jaco2_wrist_singularity_halts_motion_into_it_and_lets_the_arm_back_out(
    jaco2: RobotModel,
) -> None:
    q = jaco2.start_joint_positions_rad.copy()
    q[4] = math.pi + 0.2  # the wrist near straight: condition number about 57
    condition = condition_number(jaco2.effector_pose_and_jacobian(q)[1])
    assert condition > 30.0
    jacobian_at = lambda angles: jaco2.effector_pose_and_jacobian(angles)[1]  # noqa: E731
    into = np.zeros(6)
    into[4] = -0.2
    assert limit_singularity(into, q, condition, jacobian_at, 17.0, 30.0, 2.0).reasons == (
        "singularity_halt",
    )
    out = limit_singularity(-into, q, condition, jacobian_at, 17.0, 30.0, 2.0)
    assert out.leaving and out.scale > 0.0


# Workspace rules --------------------------------------------------------------------------------------


def test_box_validates_and_is_frozen() -> None:
    with pytest.raises(ValueError, match="below max_m"):
        Box(np.ones(3), np.zeros(3))
    with pytest.raises(ValueError, match="3 coordinates"):
        Box(np.zeros(2), np.ones(2))
    box = Box.from_config(BoxConfig(min_m=(0.0, 0.0, 0.0), max_m=(1.0, 2.0, 3.0)))
    with pytest.raises(ValueError, match="read-only"):
        box.max_m[0] = 5.0
    assert box.contains(np.array([0.5, 1.0, 1.0])) and not box.contains(np.array([0.0, 1.0, 1.0]))


def test_boundaries_name_the_faces_and_measure_the_distances() -> None:
    keep_out = (Box(np.array([2.0, 0.0, 0.0]), np.array([3.0, 1.0, 1.0])),)
    rules = {rule.label: rule for rule in boundaries_near(np.array([0.9, 0.5, 0.5]), UNIT, keep_out)}
    assert rules["workspace:x_max"].distance_m == pytest.approx(0.1)
    assert rules["workspace:x_max"].forbidden_direction == (1.0, 0.0, 0.0)
    assert rules["keep_out:0:x_min"].distance_m == pytest.approx(1.1)
    inside = boundaries_near(np.array([2.1, 0.5, 0.5]), UNIT, keep_out)[-1]
    assert inside.label == "keep_out:0:x_min"
    assert inside.distance_m == pytest.approx(-0.1)
    assert inside.forbidden_direction == (1.0, 0.0, 0.0)  # deeper, away from the nearest face


def test_the_outgoing_component_is_removed_near_a_face_and_the_rest_kept() -> None:
    jacobian = np.vstack([np.eye(3), np.zeros((3, 3))])  # joints are the effector's x, y, z
    position = np.array([0.999, 0.5, 0.5])
    result = limit_boundaries(
        np.array([0.1, 0.05, 0.0]), np.zeros(3), jacobian, position, UNIT, (), NO_LOCK, 1.0, 0.01
    )
    assert result.reasons == ("workspace:x_max",)
    # What is left along x is below the residual tolerance of 1 um/s.
    assert_allclose(result.joint_velocities_rad_s, [0.0, 0.05, 0.0], atol=1e-6)
    inward = limit_boundaries(
        np.array([-0.1, 0.05, 0.0]), np.zeros(3), jacobian, position, UNIT, (), NO_LOCK, 1.0, 0.01
    )
    assert inward.reasons == ()
    assert_allclose(inward.joint_velocities_rad_s, [-0.1, 0.05, 0.0])  # back inside: untouched
    far = limit_boundaries(
        np.array([0.1, 0.0, 0.0]), np.zeros(3), jacobian, np.full(3, 0.5), UNIT, (), NO_LOCK, 1.0, 0.01
    )
    assert far.reasons == ()


def test_the_band_grows_with_the_speed_toward_the_face() -> None:
    jacobian = np.vstack([np.eye(3), np.zeros((3, 3))])
    position = np.array([0.95, 0.5, 0.5])  # 5 cm from x_max
    target = np.array([0.1, 0.0, 0.0])
    at_rest = limit_boundaries(target, np.zeros(3), jacobian, position, UNIT, (), NO_LOCK, 1.0, 0.01)
    assert at_rest.reasons == ()
    moving = limit_boundaries(
        target, np.array([0.4, 0.0, 0.0]), jacobian, position, UNIT, (), NO_LOCK, 1.0, 0.01
    )
    assert moving.reasons == ("workspace:x_max",)  # 0.005 + 0.4 * (0.5 / 2 + 0.01) > 0.05


def test_locked_joints_are_not_used_and_an_impossible_correction_halts() -> None:
    # Joint 1 moves the effector along x and y, joint 2 along x only, joint 3 along z.
    jacobian = np.vstack([[[1.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], np.zeros((3, 3))])
    position = np.array([0.5, 0.999, 0.5])
    target = np.array([0.1, 0.0, 0.0])  # moves +y into y_max
    locked = np.array([False, True, False])
    result = limit_boundaries(target, np.zeros(3), jacobian, position, UNIT, (), locked, 1.0, 0.01)
    # Only joint 1 moves y, and it cannot be changed without joint 2: nothing else is left.
    assert result.reasons[-1] == "boundary_halt"
    assert_array_equal(result.joint_velocities_rad_s, np.zeros(3))
    free = limit_boundaries(target, np.zeros(3), jacobian, position, UNIT, (), NO_LOCK, 1.0, 0.01)
    assert free.reasons == ("workspace:y_max",)
    velocity = jacobian[:3] @ free.joint_velocities_rad_s
    assert velocity[1] <= 1e-6 and velocity[0] == pytest.approx(0.1, abs=1e-6)  # x kept, y gone


def test_clamp_point_into_the_workspace_and_out_of_keep_out_boxes() -> None:
    point, reasons = clamp_point_to_allowed(np.array([1.5, -0.2, 0.5]), UNIT, ())
    assert_array_equal(point, [1.0, 0.0, 0.5])
    assert reasons == ("workspace:x_max", "workspace:y_min")
    keep_out = (Box(np.array([0.4, 0.4, 0.0]), np.array([0.6, 0.6, 0.45])),)
    point, reasons = clamp_point_to_allowed(np.array([0.5, 0.55, 0.3]), UNIT, keep_out)
    assert_array_equal(point, [0.5, 0.6, 0.3])
    assert reasons == ("keep_out:0:y_max",)
    # The nearest face (z_min) lies under the workspace floor: the next nearest is taken.
    low_box = (Box(np.array([0.4, 0.4, -0.5]), np.array([0.6, 0.6, 0.4])),)
    point, reasons = clamp_point_to_allowed(np.array([0.5, 0.5, 0.39]), UNIT, low_box)
    assert_array_equal(point, [0.5, 0.5, 0.4])
    assert reasons == ("keep_out:0:z_max",)


def test_clamp_point_resolves_overlapping_keep_out_boxes() -> None:
    keep_out = (
        Box(np.array([0.4, 0.4, 0.4]), np.array([0.6, 0.6, 0.6])),
        Box(np.array([0.55, 0.3, 0.3]), np.array([0.9, 0.7, 0.7])),
    )
    point, reasons = clamp_point_to_allowed(np.array([0.58, 0.5, 0.5]), UNIT, keep_out)
    assert not any(box.contains(point) for box in keep_out)
    assert reasons[0].startswith("keep_out:0:")


# Through the whole limiter, real models ---------------------------------------------------------------


def _push(
    model: RobotModel, limits: OutputLimits, direction: np.ndarray, seconds: float
) -> tuple[list[np.ndarray], set[str]]:
    """A servo pushing the effector along ``direction`` at 1 m/s (far over the cap), integrated exactly."""
    q = model.start_joint_positions_rad.copy()
    previous = np.zeros(model.joint_count)
    positions = []
    reasons: set[str] = set()
    for _ in range(round(seconds / DT_S)):
        pose, jacobian = model.effector_pose_and_jacobian(q)
        positions.append(pose.position)
        raw = damped_least_squares(jacobian, np.concatenate([direction, np.zeros(3)]), 0.02)
        result = limit_command(
            raw, previous, DT_S, q, jacobian, pose.position, False, limits,
            lambda angles: model.effector_pose_and_jacobian(angles)[1],
        )  # fmt: skip
        previous = result.joint_velocities_rad_s
        reasons.update(result.reasons)
        q = q + previous * DT_S
    return positions, reasons


def _start(model: RobotModel) -> np.ndarray:
    return model.effector_pose(model.start_joint_positions_rad).position


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
@pytest.mark.parametrize(("axis", "sign"), [(0, 1.0), (1, -1.0), (2, -1.0)])
def test_a_full_speed_push_stops_at_a_workspace_face(
    models: dict[str, RobotModel], name: str, axis: int, sign: float
) -> None:
    model = models[name]
    start = _start(model)
    face = start[axis] + sign * 0.08
    low, high = start - 0.5, start + 0.5
    (high if sign > 0 else low)[axis] = face
    limits = dataclasses.replace(OutputLimits.from_config(Config(), model), workspace=Box(low, high))
    direction = np.zeros(3)
    direction[axis] = sign
    positions, reasons = _push(model, limits, direction, 2.0)
    gaps = [sign * (face - p[axis]) for p in positions]
    assert min(gaps) >= 0.0  # never through the face
    assert gaps[-1] < 0.01  # and not stopped far from it
    assert any(reason.startswith("workspace:") for reason in reasons)


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
def test_a_full_speed_push_never_enters_a_keep_out_box(models: dict[str, RobotModel], name: str) -> None:
    model = models[name]
    start = _start(model)
    box = Box(start + np.array([-0.1, 0.08, -0.1]), start + np.array([0.1, 0.3, 0.1]))
    limits = dataclasses.replace(OutputLimits.from_config(Config(), model), keep_out=(box,))
    positions, reasons = _push(model, limits, np.array([0.0, 1.0, 0.0]), 2.0)
    assert not any(box.contains(p) for p in positions)
    assert box.min_m[1] - positions[-1][1] < 0.01
    assert "keep_out:0:y_min" in reasons


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
def test_the_effector_can_leave_a_keep_out_box_but_not_go_deeper(
    models: dict[str, RobotModel], name: str
) -> None:
    model = models[name]
    start = _start(model)
    # The effector is inside, 1 cm under the top face (its nearest).
    box = Box(start + np.array([-0.1, -0.1, -0.1]), start + np.array([0.1, 0.1, 0.01]))
    limits = dataclasses.replace(OutputLimits.from_config(Config(), model), keep_out=(box,))
    deeper, reasons = _push(model, limits, np.array([0.0, 0.0, -1.0]), 0.5)
    assert max(p[2] for p in deeper) - min(p[2] for p in deeper) < 1e-4  # held at the start height
    assert "keep_out:0:z_max" in reasons
    out, _ = _push(model, limits, np.array([0.0, 0.0, 1.0]), 0.5)
    assert not box.contains(out[-1])
    along, _ = _push(model, limits, np.array([1.0, 0.0, 0.0]), 0.5)
    assert along[-1][0] - along[0][0] > 0.02  # sideways inside stays allowed
