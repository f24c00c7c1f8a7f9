"""Bubble mode (``control.mode: bubble``): the body alone, rigid inside a neutral zone of its turn since t0,
and past it the excess drives the link's tip at a rate:

- a zone larger than any posture is body mode, bit for bit;
- crossing the zone's border the point does not jump and its velocity starts from zero;
- past the zone the tip moves at ``k (R - R_c) l``, and coming back inside stops it where it went;
- a clamp by the safety layer is taken on by the link, so holding the excess against a boundary never
  winds up.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from kit.link_scenarios import Scenario, scenarios
from numpy.testing import assert_allclose

from common.rotations import RigidPose, axis_angle_to_matrix
from daemon.config import parse_config
from daemon.config.loader import ConfigError
from daemon.control.equations import bubble_link_step, bubble_rotation
from daemon.control.virtual_link import ModeParameters, VirtualLink

ZONE_RAD = np.deg2rad(10.0)
RATE_PER_S = 2.0
DT_S = 0.005
START_POINT = np.array([0.5, 0.0, 1.0])  # the effector, 0.5 m in front of the body


def _body(turn_rad: float) -> RigidPose:
    """The body at (1, 0, 1) facing -x (toward the effector), turned ``turn_rad`` about the vertical."""
    facing = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi]))
    return RigidPose(np.array([1.0, 0.0, 1.0]), facing @ axis_angle_to_matrix(np.array([0.0, 0.0, turn_rad])))


def _link(zone_rad: float = ZONE_RAD) -> VirtualLink:
    return VirtualLink(
        "bubble", START_POINT, ModeParameters(bubble_zone_rad=zone_rad, bubble_rate_per_s=RATE_PER_S)
    )


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(scenarios())
def test_a_zone_larger_than_any_posture_is_body_mode_bit_for_bit(scenario: Scenario) -> None:
    """Clamps included: the safety layer holds the point above a floor 2 cm under its start."""
    larger = ModeParameters(bubble_zone_rad=np.pi, bubble_zone_m=1e6)
    bubble = VirtualLink("bubble", scenario.start_position_in_world, larger)
    body = VirtualLink("body", scenario.start_position_in_world)
    floor_z = scenario.start_position_in_world[2] - 0.02
    for pose, velocity in zip(scenario.poses, scenario.velocities_in_world, strict=True):
        mine, theirs = bubble.step(pose, velocity, scenario.dt_s), body.step(pose, velocity, scenario.dt_s)
        for link, point in (
            (bubble, mine.desired_position_in_world),
            (body, theirs.desired_position_in_world),
        ):
            if point[2] < floor_z:
                link.limit_desired(np.array([point[0], point[1], floor_z]), pose)
        assert np.array_equal(mine.desired_position_in_world, theirs.desired_position_in_world)
        assert np.array_equal(mine.link_in_body, theirs.link_in_body)
        assert not mine.joystick_velocity_in_world.any(), "the joystick plays no part"


def test_inside_the_zone_it_is_a_rigid_link() -> None:
    link = _link()
    link.step(_body(0.0), np.zeros(3), DT_S)
    turned = _body(0.9 * ZONE_RAD)
    out = link.step(turned, np.array([0.3, 0.3, 0.3]), DT_S)
    assert_allclose(
        out.desired_position_in_world, turned.transform_point(np.array([0.5, 0.0, 0.0])), atol=1e-12
    )
    assert out.bubble is not None and not out.bubble.past_zone
    assert out.bubble.turn_rad == pytest.approx(0.9 * ZONE_RAD)


def test_crossing_the_border_neither_jumps_nor_starts_fast() -> None:
    """The body turns steadily at 0.5 rad/s through the border: the point's step never jumps, and just
    past the border the link grows by almost nothing (its rate is proportional to the excess)."""
    link = _link()
    turn_rate_rad_s = 0.5
    previous = link.step(_body(0.0), np.zeros(3), DT_S).desired_position_in_world
    rigid_step_m = turn_rate_rad_s * DT_S * 0.5  # the tip's step with the rigid 0.5 m link
    growth = []
    for k in range(1, 200):
        before = link.link_in_body
        out = link.step(_body(turn_rate_rad_s * DT_S * k), np.zeros(3), DT_S)
        step_m = float(np.linalg.norm(out.desired_position_in_world - previous))
        assert step_m <= rigid_step_m * 1.5 + 1e-12, k
        assert out.bubble is not None
        if out.bubble.past_zone:
            growth.append(float(np.linalg.norm(out.link_in_body - before)))
        previous = out.desired_position_in_world
    assert growth and growth[0] < 1e-5, "the rate starts from zero at the border"
    assert growth[-1] > 10 * growth[0], "and grows with the excess"


def test_past_the_zone_the_tip_moves_at_the_rate_and_stops_back_inside() -> None:
    link = _link()
    link.step(_body(0.0), np.zeros(3), DT_S)
    outside = _body(2.0 * ZONE_RAD)
    held, turn_rad = bubble_rotation(_body(0.0).rotation, outside.rotation, ZONE_RAD)
    assert turn_rad == pytest.approx(2.0 * ZONE_RAD)
    before = link.link_in_body
    first = link.step(outside, np.zeros(3), DT_S)
    expected = bubble_link_step(
        before, outside.rotation, outside.position, held, outside.position, RATE_PER_S, DT_S
    )
    assert_allclose(first.link_in_body, expected, atol=1e-15)
    for _ in range(199):  # one second held out there
        out = link.step(outside, np.zeros(3), DT_S)
    # The tip went on turning the body's way (toward -y from the body's left turn, seen from the effector).
    travelled = out.desired_position_in_world - first.desired_position_in_world
    assert travelled[1] < -0.05 and abs(travelled[2]) < 1e-9
    inside = _body(0.5 * ZONE_RAD)
    back = link.step(inside, np.zeros(3), DT_S)
    still = [link.step(inside, np.zeros(3), DT_S).desired_position_in_world for _ in range(50)]
    assert_allclose(np.array(still), np.broadcast_to(back.desired_position_in_world, (50, 3)), atol=1e-12)
    assert back.bubble is not None and not back.bubble.past_zone


def test_a_clamp_is_taken_on_by_the_link_so_the_excess_never_winds_up() -> None:
    link = _link()
    link.step(_body(0.0), np.zeros(3), DT_S)
    outside = _body(3.0 * ZONE_RAD)
    boundary_y = -0.2
    for _ in range(400):  # two seconds of drift toward -y, clamped at the boundary
        out = link.step(outside, np.zeros(3), DT_S)
        if out.desired_position_in_world[1] < boundary_y:
            clamped = out.desired_position_in_world.copy()
            clamped[1] = boundary_y
            link.limit_desired(clamped, outside)
    returned = link.step(_body(0.0), np.zeros(3), DT_S)
    # Back at the t0 posture the point is back by the zone's share only, not by two seconds of drift.
    assert returned.desired_position_in_world[1] > boundary_y
    assert returned.desired_position_in_world[1] - boundary_y < 0.5 * 2 * np.sin(ZONE_RAD)


def test_the_bubble_is_configured_in_degrees_and_refused_out_of_range() -> None:
    config = parse_config({"control": {"mode": "bubble", "bubble": {"zone_deg": 15.0, "rate_per_s": 1.0}}})
    assert (config.control.mode, config.control.bubble.zone_deg, config.control.bubble.rate_per_s) == (
        "bubble", 15.0, 1.0,
    )  # fmt: skip
    with pytest.raises(ConfigError, match=r"control\.bubble\.zone_deg"):
        parse_config({"control": {"bubble": {"zone_deg": 0.0}}})


def test_the_body_alone_arms_and_stops_it() -> None:
    from kit.safety_helpers import input_frame, joystick_verdict

    from daemon.decide.gate import arm_problems, input_stop_reason

    unplugged = joystick_verdict(state="unhealthy", health="unplugged")
    frame = input_frame(1.0, RigidPose.identity(), joystick=unplugged)
    assert arm_problems("bubble", frame, None) == [], "no joystick needed: for users who cannot use one"
    no_body = input_frame(1.0, None)
    assert arm_problems("bubble", no_body, None) == [no_body.body_problem]
    assert input_stop_reason("bubble", no_body) == no_body.body_problem


def test_leaning_past_the_zone_drives_depth_at_the_rate() -> None:
    """Depth needs body translation (the paper): a lean of 5 cm toward the effector with a 3 cm zone
    moves the point 3 cm at once (rigid, inside the zone), then on at k * 2 cm/s."""
    link = _link()
    link.step(_body(0.0), np.zeros(3), DT_S)
    leaning = RigidPose(_body(0.0).position + np.array([-0.05, 0.0, 0.0]), _body(0.0).rotation)
    first = link.step(leaning, np.zeros(3), DT_S)
    assert first.desired_position_in_world[0] == pytest.approx(START_POINT[0] - 0.03, abs=1e-3)
    for _ in range(199):
        out = link.step(leaning, np.zeros(3), DT_S)
    assert out.desired_position_in_world[0] == pytest.approx(
        START_POINT[0] - 0.03 - RATE_PER_S * 0.02 * 1.0, abs=2e-3
    )
    assert out.bubble is not None and out.bubble.past_zone
    assert out.bubble.turn_rad == pytest.approx(0.0, abs=1e-12)
    assert out.bubble.displacement_m == pytest.approx(0.05)


@pytest.mark.slow  # a simulated trial of 4 targets (about 25 s of simulated time)
def test_the_simulated_participant_reaches_every_target_using_the_rate() -> None:
    """With a zone of 3 degrees and 1 cm the targets (15 cm away, the link about 1 m) lie past it: the
    participant leans out to make the tip travel, and comes back; every target is reached, from the
    published states alone the rate was used, and the joystick never moved the point."""
    import asyncio

    from daemon.clock import SimulatedClock
    from daemon.config.models import Config
    from daemon.runtime import Daemon
    from protocol.state import StateMessage

    document = {
        "zenoh": {"enabled": False},
        "control": {"mode": "bubble", "bubble": {"zone_deg": 3.0, "zone_m": 0.01}},
        "task": {"sphere_targets": 2},
    }
    states: list[StateMessage] = []
    with Daemon(Config.model_validate(document), SimulatedClock()) as daemon:
        daemon.pipeline.displays.append(states.append)
        asyncio.run(daemon.run(duration_s=90.0, until_trial_done=True))
        trial = daemon.pipeline.task.trial
        assert trial is not None and trial.done
        assert [result.reached for result in trial.results] == [True] * 4
    armed = [state for state in states if state.status == "armed"]
    assert armed and all(state.bubble is not None for state in armed)
    past = [state for state in armed if state.bubble is not None and state.bubble.past_zone]
    assert 0.1 * len(armed) < len(past) < 0.9 * len(armed), "out past the zone to travel, back to stop"
    assert all(state.joystick_velocity_in_world == (0.0, 0.0, 0.0) for state in armed)
    assert all(state.bubble is None for state in states if state.status == "disarmed" and state.seq < 10)


def _targets_reached(document: dict[str, object], duration_s: float) -> int:
    import asyncio

    from daemon.clock import SimulatedClock
    from daemon.config.models import Config
    from daemon.runtime import Daemon

    with Daemon(Config.model_validate(document), SimulatedClock()) as daemon:
        asyncio.run(daemon.run(duration_s=duration_s, until_trial_done=True))
        trial = daemon.pipeline.task.trial
        assert trial is not None
        return sum(result.reached for result in trial.results)


@pytest.mark.slow  # two simulated trials of 2 targets
def test_a_participant_who_can_barely_move_reaches_with_a_bubble_fitted_to_its_range() -> None:
    """A mobility profile of 3.4 degrees of trunk motion each way and 2 cm of lean: in body mode the
    first sphere point (15 cm away) is out of reach; in bubble mode with a zone inside that range
    (2 degrees, 1 cm) the rate takes the tip there and back."""
    profile = {"posture_limits_rad": [0.06, 0.06, 0.06], "body_step_range_m": 0.02}
    common = {"zenoh": {"enabled": False}, "task": {"sphere_targets": 1}, "simulated_operator": profile}
    # 12 s, twice what the bubble takes per target: with 3.4 degrees and a 1 m link body mode moves the
    # tip some 6 cm at most.
    body = _targets_reached({**common, "control": {"mode": "body"}}, duration_s=12.0)
    fitted = {"mode": "bubble", "bubble": {"zone_deg": 2.0, "zone_m": 0.01}}
    bubble = _targets_reached({**common, "control": fitted}, duration_s=40.0)
    assert body == 0, "the first target stays out of reach"
    assert bubble == 2
