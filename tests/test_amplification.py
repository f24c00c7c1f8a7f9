"""The amplification of the body's motion since t0 (``control.amplification``): its identities with the
paper's modes, and the same scaling in every mode that uses the body."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from common.rotations import RigidPose, axis_angle_to_matrix
from daemon.control.equations import amplified_body_pose, amplify_rotation
from daemon.control.virtual_link import ModeParameters, VirtualLink

DT_S = 0.005
START_POINT = np.array([0.0, 0.0, 1.0])  # the effector, 1 m in front of the body
FACING = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi]))  # the body faces -x, toward the effector
BODY_AT = np.array([1.0, 0.0, 1.0])


def _body(turn: np.ndarray, offset: np.ndarray | None = None) -> RigidPose:
    """The body turned by ``turn`` (a rotation vector in its own frame at t0) and moved by ``offset``."""
    position = BODY_AT if offset is None else BODY_AT + offset
    return RigidPose(position, FACING @ axis_angle_to_matrix(turn))


def _path(steps: int = 120) -> list[RigidPose]:
    """A body turning and leaning smoothly in every axis."""
    rng = np.random.default_rng(4)
    turn_rate, lean_rate = rng.normal(0.0, 0.3, 3), rng.normal(0.0, 0.05, 3)
    return [_body(turn_rate * k * DT_S, lean_rate * k * DT_S) for k in range(steps)]


def test_a_gain_of_one_is_the_body_itself_and_the_formula_agrees_to_rounding() -> None:
    start, now = _body(np.zeros(3)), _body(np.array([0.1, -0.2, 0.3]), np.array([0.01, 0.02, 0.0]))
    rotation, position = amplified_body_pose(
        start.rotation, start.position, now.rotation, now.position, 1.0, 1.0
    )
    assert rotation is now.rotation and position is now.position, "the paper's path, the same arrays"
    assert_allclose(amplify_rotation(start.rotation, now.rotation, 1.0), now.rotation, atol=1e-14)


def test_at_t0_the_amplified_pose_is_the_body_pose_exactly() -> None:
    start = _body(np.array([0.1, -0.2, 0.3]))
    rotation, position = amplified_body_pose(
        start.rotation, start.position, start.rotation, start.position, 3.0, 7.0
    )
    assert np.array_equal(rotation, start.rotation) and np.array_equal(position, start.position)


@pytest.mark.parametrize("mode", ["body", "dual", "mixed", "bubble"])
def test_gains_of_one_are_the_paper_modes_bit_for_bit(mode: str) -> None:
    ones = VirtualLink(mode, START_POINT, ModeParameters(rotation_gain=1.0, translation_gain=1.0))  # type: ignore[arg-type]
    default = VirtualLink(mode, START_POINT)  # type: ignore[arg-type]
    velocity = np.array([0.02, -0.01, 0.03])
    for pose in _path():
        mine, theirs = ones.step(pose, velocity, DT_S), default.step(pose, velocity, DT_S)
        assert np.array_equal(mine.desired_position_in_world, theirs.desired_position_in_world)
        assert np.array_equal(mine.link_in_body, theirs.link_in_body)


@pytest.mark.parametrize("gain", [0.5, 2.0, 3.5])
def test_the_gain_scales_the_tips_angle_about_the_body(gain: float) -> None:
    """A turn of the body about its up axis (across the link) swings the tip k times as far."""
    link = VirtualLink("body", START_POINT, ModeParameters(rotation_gain=gain))
    link.step(_body(np.zeros(3)), np.zeros(3), DT_S)
    turn_rad = 0.05
    tip = link.step(_body(np.array([0.0, 0.0, turn_rad])), np.zeros(3), DT_S).desired_position_in_world
    before, after = START_POINT - BODY_AT, tip - BODY_AT
    angle = np.arccos(before @ after / (np.linalg.norm(before) * np.linalg.norm(after)))
    assert angle == pytest.approx(gain * turn_rad, rel=1e-9)
    assert np.linalg.norm(after) == pytest.approx(np.linalg.norm(before), rel=1e-12), "the link is rigid"


def test_the_translation_gain_scales_the_bodys_displacement() -> None:
    link = VirtualLink("body", START_POINT, ModeParameters(translation_gain=6.0))
    link.step(_body(np.zeros(3)), np.zeros(3), DT_S)
    lean = np.array([-0.01, 0.005, 0.002])
    tip = link.step(_body(np.zeros(3), lean), np.zeros(3), DT_S).desired_position_in_world
    assert_allclose(tip - START_POINT, 6.0 * lean, atol=1e-12)


def test_dual_mode_with_a_gain_and_a_still_body_is_joystick_mode() -> None:
    still = _body(np.array([0.02, 0.01, -0.03]))
    dual = VirtualLink("dual", START_POINT, ModeParameters(rotation_gain=3.0, translation_gain=5.0))
    joystick = VirtualLink("joystick", START_POINT)
    rng = np.random.default_rng(7)
    for _ in range(200):
        velocity = rng.normal(0.0, 0.05, 3)
        mine, theirs = dual.step(still, velocity, DT_S), joystick.step(still, velocity, DT_S)
        assert_allclose(mine.desired_position_in_world, theirs.desired_position_in_world, atol=1e-12)


@pytest.mark.parametrize("mode", ["body", "dual", "mixed", "bubble"])
def test_re_anchoring_with_a_gain_never_jumps(mode: str) -> None:
    """A re-attach, a lost body pose and a mode switch each start a new t0 at the current point: the
    step there is no larger than the steps of the smooth motion around it."""
    link = VirtualLink(mode, START_POINT, ModeParameters(rotation_gain=4.0, translation_gain=8.0))  # type: ignore[arg-type]
    poses = _path(200)
    points = [link.step(poses[0], np.zeros(3), DT_S).desired_position_in_world]
    events = {60: link.reattach, 120: lambda: link.step(None, np.zeros(3), DT_S), 160: None}
    for k, pose in enumerate(poses[1:], start=1):
        if k == 160:
            link.set_mode("body" if mode != "body" else "dual")
        elif k in events:
            events[k]()  # type: ignore[misc]
        points.append(link.step(pose, np.zeros(3), DT_S).desired_position_in_world)
    steps = np.linalg.norm(np.diff(np.array(points), axis=0), axis=1)  # steps[k - 1]: into point k
    for k in events:
        around = np.concatenate([steps[k - 6 : k - 1], steps[k + 1 : k + 6]])
        assert steps[k - 1] <= 1.5 * around.max(), (k, steps[k - 1], around.max())


def test_bubble_mode_amplifies_the_posture_inside_the_zone_and_the_excess_past_it() -> None:
    zone_rad = 0.05
    parameters = ModeParameters(bubble_zone_rad=zone_rad, bubble_zone_m=1.0, bubble_rate_per_s=2.0)
    amplified = VirtualLink(
        "bubble",
        START_POINT,
        ModeParameters(bubble_zone_rad=zone_rad, bubble_zone_m=1.0, bubble_rate_per_s=2.0, rotation_gain=3.0),
    )
    plain = VirtualLink("bubble", START_POINT, parameters)
    for link in (amplified, plain):
        link.step(_body(np.zeros(3)), np.zeros(3), DT_S)
    inside = _body(np.array([0.0, 0.0, 0.04]))  # the zone is the body's own turn: 0.04 < 0.05
    tips = [link.step(inside, np.zeros(3), DT_S).desired_position_in_world for link in (amplified, plain)]
    angles = [
        np.arccos((START_POINT - BODY_AT) @ (tip - BODY_AT) / np.linalg.norm(tip - BODY_AT)) for tip in tips
    ]
    assert angles[0] == pytest.approx(3.0 * angles[1], rel=1e-9) and angles[1] == pytest.approx(0.04)
    assert amplified.bubble is not None and not amplified.bubble.past_zone
    past = _body(np.array([0.0, 0.0, 0.07]))  # 0.02 past the zone: the amplified lead drives the tip
    moved = []
    for link in (amplified, plain):
        held = link.step(past, np.zeros(3), DT_S).desired_position_in_world
        after = link.step(past, np.zeros(3), DT_S).desired_position_in_world
        moved.append(np.linalg.norm(after - held))
    assert moved[0] == pytest.approx(3.0 * moved[1], rel=0.02), "k times the lead, k times the speed"


def test_about_a_pivot_a_turn_is_amplified_as_a_turn_and_never_as_a_lean() -> None:
    """A body turning about a pivot 0.35 m below its frame (a thorax's lower back) moves its frame too;
    with the pivot configured, that motion is part of the turn: the tip swings k_r times the turn about
    the pivot, whatever the translation gain, and a step of the pivot moves it k_t times."""
    pivot = np.array([0.0, 0.0, -0.35])
    start = _body(np.zeros(3))
    pivot_in_world = start.position + start.rotation @ pivot

    def about_pivot(turn: np.ndarray, step: np.ndarray) -> RigidPose:
        rotation = start.rotation @ axis_angle_to_matrix(turn)
        return RigidPose(pivot_in_world + step - rotation @ pivot, rotation)

    parameters = ModeParameters(rotation_gain=2.0, translation_gain=9.0, pivot_in_body=(0.0, 0.0, -0.35))
    link = VirtualLink("body", START_POINT, parameters)
    link.step(start, np.zeros(3), DT_S)
    tilt = np.array([0.0, -0.05, 0.0])
    tip = link.step(about_pivot(tilt, np.zeros(3)), np.zeros(3), DT_S).desired_position_in_world
    lever = start.rotation.T @ (START_POINT - pivot_in_world)
    expected = pivot_in_world + start.rotation @ axis_angle_to_matrix(2.0 * tilt) @ lever
    assert_allclose(tip, expected, atol=1e-12)
    step = np.array([-0.01, 0.0, 0.0])
    stepped = link.step(about_pivot(tilt, step), np.zeros(3), DT_S).desired_position_in_world
    assert_allclose(stepped - tip, 9.0 * step, atol=1e-12)
