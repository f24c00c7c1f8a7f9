"""The browser view's scene, built from state messages alone (pure: no server, no browser)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from apps.view.scene import (
    DESIRED_RGB,
    EFFECTOR_RGB,
    KEEP_OUT_RGB,
    LINK_RGB,
    ROBOT_RGB,
    TARGET_RGB,
    FixedBoxes,
    RobotLinks,
    Scene,
    Sphere,
    TickRate,
    build_scene,
)
from daemon.config import parse_config
from daemon.control.robot_model import RobotModel
from daemon.record import read_recording
from protocol.session import SessionMessage
from protocol.state import BoxMessage, KeepOutMessage, StateMessage

RECORDINGS = Path(__file__).parent / "recordings"


@pytest.fixture(scope="module")
def body_states() -> tuple[StateMessage, ...]:
    return read_recording(RECORDINGS / "body-gen3.mcap").states


@pytest.fixture(scope="module")
def jaco_states() -> tuple[StateMessage, ...]:
    return read_recording(RECORDINGS / "joystick-jaco2.mcap").states


def _armed_with_target(states: tuple[StateMessage, ...]) -> StateMessage:
    return next(s for s in states if s.status == "armed" and s.target is not None and s.t > 1.0)


def _sphere(scene: Scene, name: str) -> Sphere:
    return next(s for s in scene.spheres if s.name == name)


FIXED = FixedBoxes.from_config(parse_config({"safety": {"keep_out_boxes_in_world": [
    {"min_m": [1.2, -0.3, 0.0], "max_m": [1.9, 0.3, 1.2]}
]}}))  # fmt: skip


def test_the_spheres_and_the_link_are_where_the_state_puts_them(gen3: RobotModel, body_states) -> None:
    state = _armed_with_target(body_states)
    scene = build_scene(state, RobotLinks(gen3), FIXED)
    effector, desired = _sphere(scene, "/effector"), _sphere(scene, "/desired")
    assert (effector.centre_in_world, effector.rgb) == (state.effector_position_in_world, EFFECTOR_RGB)
    assert (desired.centre_in_world, desired.rgb) == (state.desired_position_in_world, DESIRED_RGB)
    link = next(s for s in scene.segments if s.name == "/link")
    assert state.body_pose_in_world is not None
    np.testing.assert_array_equal(
        link.points_in_world, [[state.body_pose_in_world.position, state.desired_position_in_world]]
    )
    assert link.rgb == LINK_RGB
    body = next(f for f in scene.frames if f.name == "/body")
    assert body.quat_xyzw == state.body_pose_in_world.quat_xyzw
    assert state.target is not None
    tolerance = _sphere(scene, "/target/tolerance")
    assert tolerance.centre_in_world == state.target.position_in_world
    assert (tolerance.radius_m, tolerance.rgb) == (state.target.radius, TARGET_RGB)
    assert 0.0 < tolerance.opacity < 1.0
    assert _sphere(scene, "/target/centre").radius_m < state.target.radius


@pytest.mark.parametrize("name", ["gen3", "jaco2"])
def test_the_robot_is_drawn_from_the_model_and_ends_at_the_published_effector(
    models: dict[str, RobotModel], body_states, jaco_states, name: str
) -> None:
    """The model's chain at the state's joints ends where the daemon's own FK put the effector: the
    viewer draws the arm the daemon controls, from the message alone."""
    state = _armed_with_target(body_states if name == "gen3" else jaco_states)
    scene = build_scene(state, RobotLinks(models[name]), FIXED)
    links = next(s for s in scene.segments if s.name == "/robot/links")
    assert links.rgb == ROBOT_RGB
    np.testing.assert_allclose(links.points_in_world[0, 0], [0.0, 0.0, 0.0], atol=1e-12)  # W is the base
    np.testing.assert_allclose(links.points_in_world[-1, 1], state.effector_position_in_world, atol=1e-9)
    np.testing.assert_array_equal(links.points_in_world[1:, 0], links.points_in_world[:-1, 1])  # one chain
    (joints,) = scene.points
    assert joints.name == "/robot/joints" and joints.rgb == ROBOT_RGB
    np.testing.assert_array_equal(joints.points_in_world, links.points_in_world[:, 0])  # but the effector
    assert all(np.ptp(links.points_in_world[:, :, k]) > 0.0 for k in (0, 2))


def test_a_placed_base_moves_the_drawn_robot(body_states) -> None:
    config = parse_config({"robot": {"base_pose_in_world": {"position_m": [0.0, 0.0, 0.7]}}})
    scene = build_scene(_armed_with_target(body_states), RobotLinks.from_config(config), FIXED)
    links = next(s for s in scene.segments if s.name == "/robot/links")
    np.testing.assert_allclose(links.points_in_world[0, 0], [0.0, 0.0, 0.7], atol=1e-12)


def test_the_configured_boxes_are_drawn_with_the_pseudo_inverse(gen3: RobotModel, body_states) -> None:
    state = _armed_with_target(body_states)
    assert state.keep_out is None
    boxes = {box.name: box for box in build_scene(state, RobotLinks(gen3), FIXED).boxes}
    assert set(boxes) == {"/workspace", "/keep_out/fixed/0"}
    keep_out = boxes["/keep_out/fixed/0"]
    assert keep_out.centre_in_world == pytest.approx((1.55, 0.0, 0.6))
    assert keep_out.half_extents_m == pytest.approx((0.35, 0.3, 0.6))
    assert keep_out.rgb == KEEP_OUT_RGB and not keep_out.wireframe
    assert boxes["/workspace"].wireframe
    assert boxes["/workspace"].half_extents_m == pytest.approx((0.9, 0.9, 0.575))


def test_the_qp_states_boxes_are_drawn_where_the_state_places_them(gen3: RobotModel, body_states) -> None:
    """With the QP servo the state's keep_out is the truth: a body box turns and moves with the body."""
    turned = (0.0, 0.0, np.sin(0.3), np.cos(0.3))
    keep_out = KeepOutMessage(
        boxes=(
            BoxMessage(kind="fixed", index=0, center_in_world=(1.5, 0.0, 0.6), quat_xyzw=(0.0, 0.0, 0.0, 1.0),
                       half_extents_m=(0.3, 0.3, 0.6)),
            BoxMessage(kind="body", index=0, center_in_world=(1.2, 0.1, 0.5), quat_xyzw=turned,
                       half_extents_m=(0.1, 0.2, 0.05)),
        ),
        arm_points=(),
    )  # fmt: skip
    state = _armed_with_target(body_states).model_copy(update={"keep_out": keep_out})
    boxes = {box.name: box for box in build_scene(state, RobotLinks(gen3), FIXED).boxes}
    assert set(boxes) == {"/workspace", "/keep_out/fixed/0", "/keep_out/body/0"}
    body = boxes["/keep_out/body/0"]
    assert (body.centre_in_world, body.quat_xyzw, body.half_extents_m) == (
        (1.2, 0.1, 0.5), turned, (0.1, 0.2, 0.05)
    )  # fmt: skip


def test_without_a_body_pose_there_is_no_link_and_no_frame(gen3: RobotModel, body_states) -> None:
    state = body_states[0].model_copy(update={"body_pose_in_world": None, "target": None})
    scene = build_scene(state, RobotLinks(gen3), FIXED)
    assert {"/link", "/body", "/target/centre", "/target/tolerance"}.isdisjoint(scene.names())
    assert {"/effector", "/desired", "/robot/links"} <= scene.names()


def test_a_state_of_another_arm_is_refused(jaco2: RobotModel, body_states) -> None:
    with pytest.raises(ValueError, match="7 joints, the model 6"):
        build_scene(body_states[0], RobotLinks(jaco2), FIXED)


def test_the_text_names_mode_status_reasons_trial_target_and_rates(gen3: RobotModel, body_states) -> None:
    state = _armed_with_target(body_states).model_copy(
        update={"reasons": ("speed_limited", "joint_limit:4"), "stop_reason": "body_stale"}
    )
    session = SessionMessage(
        t=state.t, participant="P07", phase="trial", trial_index=4, trial_name="Body 2", trial_mode="body",
        trial_count=7, trials_complete=4, attempt=1, target_index=3, target_count=30,
        target_position_in_world=(0.6, 0.0, 0.5), target_radius_m=0.02, gain_m_s=0.2,
        gains_m_s=(0.1, 0.2), gain_kept=True, prompt="Body 2: reach the target",
    )  # fmt: skip
    text = "\n".join(build_scene(state, RobotLinks(gen3), FIXED, session, 199.6, 12).text)
    for expected in (
        "mode: body", "status: armed", "reasons: speed_limited, joint_limit:4", "last stop: body_stale",
        "trial Body 2 (4/7)", "target: 4/30", "loop rate: 200 Hz", "states not drawn: 12",
    ):  # fmt: skip
        assert expected in text
    alone = "\n".join(build_scene(state, RobotLinks(gen3), FIXED).text)
    assert f"target: {state.target.index + 1}" in alone and "loop rate: -" in alone  # type: ignore[union-attr]
    assert "states not drawn" not in alone


def test_the_tick_rate_counts_ticks_not_messages() -> None:
    """A throttled publisher (every 10th tick) still shows the daemon's 200 Hz, not 20 Hz."""
    rate = TickRate(window_s=1.0)
    assert rate.add(0.0, 0) is None
    for k in range(1, 40):
        hz = rate.add(k * 0.05, k * 10)
    assert hz == pytest.approx(200.0)
    assert rate.add(0.5, 100) is None  # back in time (a scrub, a new run): it starts again
