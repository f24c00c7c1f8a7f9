"""Per-axis mixing (``control.mode: mixed``): each axis of the body frame at t0 takes its motion from the
body or from the joystick, with the identities that tie it to the paper's modes:

- every axis on the body is body mode; every axis on the joystick is joystick mode;
- with a still body it moves along the joystick's axes as dual mode does, and not along the body's;
- along each axis of the body frame at t0 the desired point moves exactly as its input moves it;
- a clamp by the safety layer is taken on by the joystick's axes only, so pushing on never winds up.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.link_scenarios import Scenario, scenarios
from numpy.testing import assert_allclose

from common.rotations import RigidPose, axis_angle_to_matrix
from common.vocabulary import ControlMode
from daemon.config import parse_config
from daemon.config.loader import ConfigError
from daemon.control.equations import mixed_point, shape_link
from daemon.control.virtual_link import DEPTH_FROM_JOYSTICK, ModeParameters, VirtualLink

ATOL_M = 1e-9
axes = st.tuples(st.booleans(), st.booleans(), st.booleans())


def _run(
    mode: ControlMode, scenario: Scenario, from_body: tuple[bool, bool, bool] = DEPTH_FROM_JOYSTICK
) -> np.ndarray:
    link = VirtualLink(mode, scenario.start_position_in_world, ModeParameters(from_body))
    desired = []
    for pose, velocity in zip(scenario.poses, scenario.velocities_in_world, strict=True):
        output = link.step(pose, velocity, scenario.dt_s)
        assert not output.holding
        desired.append(output.desired_position_in_world)
    return np.array(desired)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(scenarios())
def test_every_axis_on_the_body_is_body_mode(scenario: Scenario) -> None:
    assert_allclose(_run("mixed", scenario, (True, True, True)), _run("body", scenario), atol=ATOL_M)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(scenarios())
def test_every_axis_on_the_joystick_is_joystick_mode(scenario: Scenario) -> None:
    assert_allclose(_run("mixed", scenario, (False, False, False)), _run("joystick", scenario), atol=ATOL_M)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(scenarios(still_body=True), axes)
def test_with_a_still_body_it_is_dual_mode_on_the_joystick_axes(
    scenario: Scenario, from_body: tuple[bool, bool, bool]
) -> None:
    mixed, dual = _run("mixed", scenario, from_body), _run("dual", scenario)
    start, rotation_t0 = scenario.start_position_in_world, scenario.poses[0].rotation
    for k in range(3):
        expected = np.zeros(len(mixed)) if from_body[k] else (dual - start) @ rotation_t0[:, k]
        assert_allclose((mixed - start) @ rotation_t0[:, k], expected, atol=ATOL_M)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(scenarios(), axes)
def test_each_axis_moves_as_its_own_input(scenario: Scenario, from_body: tuple[bool, bool, bool]) -> None:
    """In the body frame at t0: a body axis moves as the rigid link's tip (body mode), a joystick axis
    as the joystick's travel (Eq. 3's integral)."""
    mixed = _run("mixed", scenario, from_body)
    body = _run("body", scenario)
    start = scenario.start_position_in_world
    rotation_t0 = scenario.poses[0].rotation
    travel = np.cumsum(scenario.velocities_in_world * scenario.dt_s, axis=0)
    for k in range(3):
        moved = (mixed - start) @ rotation_t0[:, k]
        expected = (body - start) @ rotation_t0[:, k] if from_body[k] else travel @ rotation_t0[:, k]
        assert_allclose(moved, expected, atol=ATOL_M)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(scenarios(), axes)
def test_the_pure_function_is_the_links_step(scenario: Scenario, from_body: tuple[bool, bool, bool]) -> None:
    """:func:`mixed_point` with the link shaped at t0 gives the link's desired point, step by step."""
    first = scenario.poses[0]
    link_t0 = shape_link(first.rotation, first.position, scenario.start_position_in_world)
    travel = np.cumsum(scenario.velocities_in_world * scenario.dt_s, axis=0)
    expected = [
        mixed_point(
            scenario.start_position_in_world, first.rotation, pose.transform_point(link_t0), j, from_body
        )
        for pose, j in zip(scenario.poses, travel, strict=True)
    ]
    assert_allclose(_run("mixed", scenario, from_body), np.array(expected), atol=ATOL_M)


def test_a_clamp_on_a_joystick_axis_does_not_wind_up() -> None:
    """Pushed past a boundary along depth, the point stays on it (the clamp becomes the joystick's
    travel), and the first push back moves it at once; the body's axes are not written back."""
    body = RigidPose(
        np.array([1.0, 0.0, 1.0]), axis_angle_to_matrix(np.array([0.0, 0.0, np.pi]))
    )  # facing -x
    link = VirtualLink("mixed", np.array([0.5, 0.0, 1.0]))
    dt_s, boundary_x = 0.01, 0.4
    forward = np.array([-0.2, 0.0, 0.0])  # the body's forward (its X at t0) is -x in W
    for _ in range(200):  # 2 s at 0.2 m/s: 40 cm asked, 10 cm allowed
        out = link.step(body, forward, dt_s)
        if out.desired_position_in_world[0] < boundary_x:
            clamped = out.desired_position_in_world.copy()
            clamped[0] = boundary_x
            link.limit_desired(clamped, body)
    back = link.step(body, -forward, dt_s)
    assert back.desired_position_in_world[0] == pytest.approx(boundary_x + 0.2 * dt_s, abs=1e-12)


def _yawed_body(yaw_rad: float, offset_in_world: np.ndarray | None = None) -> RigidPose:
    """A body at (1, 0, 1) facing -x, turned ``yaw_rad`` about the vertical, moved by ``offset_in_world``."""
    facing = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi + yaw_rad]))
    position = np.array([1.0, 0.0, 1.0]) + (np.zeros(3) if offset_in_world is None else offset_in_world)
    return RigidPose(position, facing)


def _clamp_y(link: VirtualLink, out_point: np.ndarray, body: RigidPose, wall_y: float) -> None:
    if out_point[1] > wall_y:
        clamped = out_point.copy()
        clamped[1] = wall_y
        link.limit_desired(clamped, body)


def test_a_clamp_caused_by_the_body_is_never_taken_on_by_the_joystick() -> None:
    """The body (turned 10 degrees, so its axes are not the wall's) moves sideways into a wall with the
    hand at rest: the point stops at the wall, and once the body is back the point is back at t0."""
    link = VirtualLink("mixed", np.array([0.5, 0.0, 1.0]))
    start = link.step(_yawed_body(0.17), np.zeros(3), 0.01).desired_position_in_world
    for k in range(1, 101):  # 10 cm to the +y side, into a wall 2 cm away
        body = _yawed_body(0.17, np.array([0.0, 0.001 * k, 0.0]))
        out = link.step(body, np.zeros(3), 0.01)
        _clamp_y(link, out.desired_position_in_world, body, start[1] + 0.02)
    back = link.step(_yawed_body(0.17), np.zeros(3), 0.01)
    assert_allclose(back.desired_position_in_world, start, atol=1e-12)


def test_a_joystick_push_into_an_oblique_wall_never_winds_up() -> None:
    """Depth pushed for 2 s against a wall oblique to it (the body turned 30 degrees): the point slides
    along the wall, and the first tick of a push back takes it off the wall."""
    body = _yawed_body(-0.52)  # its forward: -x and +y, into the wall
    link = VirtualLink("mixed", np.array([0.5, 0.0, 1.0]))
    start = link.step(body, np.zeros(3), 0.01).desired_position_in_world
    forward = -body.rotation[:, 0] * -0.1  # along the body's X (its depth) at 0.1 m/s
    wall_y = start[1] + 0.02
    for _ in range(200):
        out = link.step(body, forward, 0.01)
        _clamp_y(link, out.desired_position_in_world, body, wall_y)
    on_wall = link.desired_position_in_world
    assert on_wall[1] == pytest.approx(wall_y) and abs(on_wall[0] - start[0]) > 0.02, "it slid along"
    back = link.step(body, -forward, 0.01)
    assert back.desired_position_in_world[1] < wall_y - 1e-4, "no wound-up travel holds it on the wall"


def test_the_axes_are_configured_by_name_and_refused_otherwise() -> None:
    config = parse_config(
        {"control": {"mode": "mixed", "mixing": {"axes_from": ["body", "joystick", "body"]}}}
    )
    assert config.control.mode == "mixed"
    assert config.control.mixing.axes_from == ("body", "joystick", "body")
    assert parse_config({}).control.mixing.axes_from == ("joystick", "body", "body")  # depth on the joystick
    with pytest.raises(ConfigError, match=r"control\.mixing\.axes_from"):
        parse_config({"control": {"mixing": {"axes_from": ["body", "head", "body"]}}})


def test_both_inputs_must_be_usable_to_arm_and_either_stops_it() -> None:
    """Mixed mode drives the point with both inputs: arming needs both, and losing either stops."""
    from kit.safety_helpers import input_frame, joystick_verdict

    from daemon.decide.gate import arm_problems, input_stop_reason

    no_body = input_frame(1.0, None)
    unplugged = input_frame(
        1.0, RigidPose.identity(), joystick=joystick_verdict(state="unhealthy", health="unplugged")
    )
    assert arm_problems("mixed", input_frame(1.0, RigidPose.identity()), None) == []
    assert arm_problems("mixed", no_body, None) == [no_body.body_problem]
    assert arm_problems("mixed", unplugged, None) == ["joystick_unplugged"]
    assert input_stop_reason("mixed", no_body) == no_body.body_problem
    assert input_stop_reason("mixed", unplugged) == "joystick_unplugged"
    assert arm_problems("joystick", no_body, None) == [], "the paper's joystick mode needs no body"
