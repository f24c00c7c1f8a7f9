"""daemon.control.virtual_link: the paper's three modes and the re-anchoring rule, as property tests.

Every test runs :class:`VirtualLink` for many steps over a random body trajectory (small random
increments of rotation and position per step, as a tracked thorax moves between two samples) and
random joystick velocities, and checks the paper's identities (Section "Teleoperation control
modes", Eqs. 3-6):

- dual mode equals joystick mode when the body is still, and body mode when the joystick rests;
- body mode is a rigid link: desired = R(body) link + p(body) with a constant link;
- joystick mode moves the desired point by v dt exactly; dual mode moves the link by R^T v dt;
- re-attaching, switching mode and losing/recovering the body pose never make the desired point jump.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.link_scenarios import Scenario, scenarios, start_poses
from numpy.testing import assert_allclose

from common.rotations import RigidPose, axis_angle_to_matrix, matrix_to_axis_angle
from common.vocabulary import MODES, ControlMode
from daemon.control.equations import shape_link
from daemon.control.virtual_link import DEPTH_FROM_JOYSTICK, ModeParameters, VirtualLink

ATOL_M = 1e-9


def _run(mode: ControlMode, scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Desired positions and links, one row per step."""
    link = VirtualLink(mode, scenario.start_position_in_world)
    desired, links = [], []
    for pose, velocity in zip(scenario.poses, scenario.velocities_in_world, strict=True):
        output = link.step(pose, velocity, scenario.dt_s)
        assert not output.holding
        desired.append(output.desired_position_in_world)
        links.append(output.link_in_body)
    return np.array(desired), np.array(links)


# The paper's equivalences ------------------------------------------------------------------------
@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(scenarios(still_body=True))
def test_dual_equals_joystick_when_body_is_still(scenario: Scenario) -> None:
    dual, _ = _run("dual", scenario)
    joystick, _ = _run("joystick", scenario)
    assert_allclose(dual, joystick, atol=ATOL_M)
    # ... and both are Eq. 3: the start plus the integral of the joystick velocity.
    integral = np.cumsum(scenario.velocities_in_world * scenario.dt_s, axis=0)
    assert_allclose(joystick, scenario.start_position_in_world + integral, atol=ATOL_M)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(scenarios(resting_joystick=True))
def test_dual_equals_body_when_joystick_rests(scenario: Scenario) -> None:
    dual, dual_links = _run("dual", scenario)
    body, body_links = _run("body", scenario)
    assert_allclose(dual, body, atol=ATOL_M)
    assert_allclose(dual_links, body_links, atol=ATOL_M)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(scenarios())
def test_body_mode_is_a_rigid_link(scenario: Scenario) -> None:
    """Eq. 4: desired = R(body) link + p(body), with the link shaped at t0 from the effector."""
    desired, links = _run("body", scenario)
    first = scenario.poses[0]
    link_t0 = shape_link(first.rotation, first.position, scenario.start_position_in_world)
    assert_allclose(links, np.broadcast_to(link_t0, links.shape), atol=ATOL_M)
    assert_allclose(desired[0], scenario.start_position_in_world, atol=ATOL_M)  # no jump at t0
    for pose, point in zip(scenario.poses, desired, strict=True):
        assert_allclose(point, pose.transform_point(link_t0), atol=ATOL_M)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(scenarios(), st.booleans())
def test_joystick_mode_moves_desired_by_v_dt(scenario: Scenario, with_body: bool) -> None:
    """Eq. 3, one step at a time; the body pose (present or not) plays no part."""
    link = VirtualLink("joystick", scenario.start_position_in_world)
    previous = scenario.start_position_in_world
    for pose, velocity in zip(scenario.poses, scenario.velocities_in_world, strict=True):
        output = link.step(pose if with_body else None, velocity, scenario.dt_s)
        assert not output.holding
        assert_allclose(output.desired_position_in_world - previous, velocity * scenario.dt_s, atol=1e-12)
        assert_allclose(output.joystick_velocity_in_world, velocity)
        if with_body:  # the displayed link runs from the body to the desired point
            assert_allclose(
                pose.transform_point(output.link_in_body), output.desired_position_in_world, atol=ATOL_M
            )
        previous = output.desired_position_in_world


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(scenarios())
def test_dual_mode_moves_link_by_rotated_velocity(scenario: Scenario) -> None:
    """Eq. 6: x_H->E*(t + dt) = x_H->E*(t) + R_W->H(t)^T v dt, and Eq. 5 for the tip."""
    desired, links = _run("dual", scenario)
    first = scenario.poses[0]
    link_t0 = shape_link(first.rotation, first.position, scenario.start_position_in_world)
    dt_s = scenario.dt_s
    assert_allclose(
        links[0], link_t0 + first.rotation.T @ scenario.velocities_in_world[0] * dt_s, atol=ATOL_M
    )
    for k in range(1, len(links)):
        rotation = scenario.poses[k].rotation
        expected_growth = rotation.T @ scenario.velocities_in_world[k] * dt_s
        assert_allclose(links[k] - links[k - 1], expected_growth, atol=ATOL_M)
        assert_allclose(desired[k], scenario.poses[k].transform_point(links[k]), atol=ATOL_M)


# No jumps ----------------------------------------------------------------------------------------
EVENTS = ("none", "none", "none", "none", "reattach", "lost", "lost", *MODES)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(scenarios(), st.sampled_from(MODES), st.data())
def test_reattach_mode_switch_and_body_loss_never_jump(
    scenario: Scenario, initial_mode: ControlMode, data: st.DataObject
) -> None:
    """At every re-anchoring the desired point moves by exactly the joystick's v dt (zero in body
    mode); between re-anchorings it moves no more than the body motion and the joystick allow."""
    events = data.draw(
        st.lists(st.sampled_from(EVENTS), min_size=len(scenario.poses), max_size=len(scenario.poses))
    )
    link = VirtualLink(initial_mode, scenario.start_position_in_world)
    dt_s = scenario.dt_s
    previous_desired = scenario.start_position_in_world
    previous_link: np.ndarray | None = None
    previous_pose: RigidPose | None = None
    anchor_due = True  # t0
    rigid_link, rotation_t0 = np.zeros(3), np.eye(3)  # mixed mode's link and body axes at its t0
    position_t0 = np.zeros(3)  # and the body's position then (the bubble's centre)
    for pose, velocity, event in zip(scenario.poses, scenario.velocities_in_world, events, strict=True):
        if event == "reattach":
            link.reattach()
            anchor_due = True
        elif event in MODES:
            anchor_due = anchor_due or event != link.mode
            link.set_mode(event)
            assert link.mode == event
        body = None if event == "lost" else pose
        output = link.step(body, velocity, dt_s)
        delta = output.desired_position_in_world - previous_desired
        applied = output.joystick_velocity_in_world

        if link.mode == "joystick":
            assert not output.holding
            assert_allclose(delta, velocity * dt_s, atol=1e-12)
            anchor_due = True  # leaving joystick mode re-anchors
        elif body is None:
            assert output.holding
            assert_allclose(delta, np.zeros(3), atol=0.0)  # holds exactly
            assert_allclose(applied, np.zeros(3))
            anchor_due = True  # the body's return re-anchors
        elif anchor_due:
            assert not output.holding
            assert_allclose(delta, applied * dt_s, atol=ATOL_M)
            anchor_due = False
            rigid_link = shape_link(pose.rotation, pose.position, previous_desired)
            rotation_t0, position_t0 = pose.rotation, pose.position
        else:
            # Continuity: |(R_k - R_k-1) l| <= angle |l|, plus the body's translation and the joystick
            # (mixed mode: a projection of the rigid link's tip motion and of the joystick's).
            assert previous_pose is not None and previous_link is not None
            turn = float(np.linalg.norm(matrix_to_axis_angle(pose.rotation @ previous_pose.rotation.T)))
            moved_link = rigid_link if link.mode == "mixed" else previous_link
            # Bubble mode: the held pose moves no more than the body, and the rate adds at most
            # k (|R - R_c| |l| + |p - p_c|) dt <= k (2 |l| + |p - p0|) dt.
            rate_dt = ModeParameters().bubble_rate_per_s * dt_s if link.mode == "bubble" else 0.0
            bound = (
                (turn + 2.0 * rate_dt) * float(np.linalg.norm(moved_link))
                + rate_dt * float(np.linalg.norm(pose.position - position_t0))
                + float(np.linalg.norm(pose.position - previous_pose.position))
                + float(np.linalg.norm(applied)) * dt_s
            )
            assert float(np.linalg.norm(delta)) <= bound + ATOL_M
        if link.mode == "mixed" and body is not None:  # the joystick's axes of the body frame at t0
            on_joystick_axes = np.where(DEPTH_FROM_JOYSTICK, 0.0, rotation_t0.T @ velocity)
            assert_allclose(applied, rotation_t0 @ on_joystick_axes, atol=1e-12)
        else:
            uses_joystick = link.mode == "joystick" or (link.mode == "dual" and body is not None)
            assert_allclose(applied, velocity if uses_joystick else np.zeros(3))
        previous_desired = output.desired_position_in_world
        previous_link = output.link_in_body
        previous_pose = body


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["body", "dual", "mixed", "bubble"])
@settings(max_examples=60, deadline=None)
@given(scenario=scenarios(), lost_steps=st.integers(1, 30), moved_while_lost=start_poses)
def test_link_reanchors_after_body_loss_without_jump(
    mode: ControlMode, scenario: Scenario, lost_steps: int, moved_while_lost: RigidPose
) -> None:
    """The body pose drops out (occlusion), the participant moves meanwhile, the pose comes back:
    the desired point holds during the loss, then continues from where it was, with a new link
    (mixed mode with every axis on the body and a bubble larger than any turn, so that the new rigid
    link carries the point alone)."""
    everything_rigid = ModeParameters((True, True, True), bubble_zone_rad=np.pi, bubble_zone_m=1e6)
    link = VirtualLink(mode, scenario.start_position_in_world, everything_rigid)
    for pose, velocity in zip(scenario.poses, scenario.velocities_in_world, strict=True):
        link.step(pose, velocity, scenario.dt_s)
    held = link.desired_position_in_world
    for _ in range(lost_steps):
        output = link.step(None, np.array([0.2, -0.1, 0.3]), scenario.dt_s)  # the joystick is ignored
        assert output.holding
        assert_allclose(output.desired_position_in_world, held, atol=0.0)
        assert_allclose(output.joystick_velocity_in_world, np.zeros(3))

    back = link.step(moved_while_lost, np.zeros(3), scenario.dt_s)
    assert not back.holding
    assert_allclose(back.desired_position_in_world, held, atol=ATOL_M)
    new_link = shape_link(moved_while_lost.rotation, moved_while_lost.position, held)
    assert_allclose(back.link_in_body, new_link, atol=ATOL_M)
    # From then on the new rigid link carries the point.
    turned = RigidPose(
        moved_while_lost.position + 0.05, moved_while_lost.rotation @ axis_angle_to_matrix([0, 0, 0.2])
    )
    after = link.step(turned, np.zeros(3), scenario.dt_s)
    assert_allclose(after.desired_position_in_world, turned.transform_point(new_link), atol=ATOL_M)


def test_mode_switch_to_the_same_mode_keeps_the_link() -> None:
    pose = RigidPose(np.array([1.0, 0.0, 1.0]), np.eye(3))
    link = VirtualLink("body", np.array([0.5, 0.0, 0.5]))
    first = link.step(pose, np.zeros(3), 0.01)
    link.set_mode("body")
    moved = RigidPose(np.array([1.1, 0.0, 1.0]), np.eye(3))
    second = link.step(moved, np.zeros(3), 0.01)
    assert_allclose(second.link_in_body, first.link_in_body)
    assert_allclose(second.desired_position_in_world, [0.6, 0.0, 0.5], atol=1e-12)


def test_outputs_are_copies() -> None:
    link = VirtualLink("dual", np.zeros(3))
    output = link.step(RigidPose.identity(), np.zeros(3), 0.01)
    output.desired_position_in_world[:] = 5.0
    output.link_in_body[:] = 5.0
    link.desired_position_in_world[:] = 5.0
    assert_allclose(link.step(RigidPose.identity(), np.zeros(3), 0.01).desired_position_in_world, np.zeros(3))
