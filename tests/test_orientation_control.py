"""Orientation control (6 DOF) in the daemon: its config, the joystick's rotations through the mapping
and the guard (a twisted cap is motion only where it drives the orientation), the pipeline turning the
effector by the joystick (and holding it by default), and a simulated trial turned by the trunk."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
import pytest
from kit.robot_tap import RobotTap
from kit.safety_helpers import (
    ScriptedInputs,
    SettableBodySource,
    SettableJoystickSource,
    arm,
    assert_commands_within_caps,
    mode_config,
    scripted_pipeline,
)
from numpy.testing import assert_allclose, assert_array_equal
from pydantic import ValidationError

from adapters.base import JoystickSample
from adapters.joystick_mapping import (
    JoystickMappingConfig,
    joystick_angular_velocity_in_world,
    joystick_velocity_from_floats,
)
from common.rotations import RigidPose, axis_angle_to_matrix, matrix_to_axis_angle, quat_to_matrix
from daemon.clock import SimulatedClock
from daemon.config.models import Config, OrientationConfig
from daemon.config.safety import AgeLimits, SafetyConfig
from daemon.control.orientation import (
    angle_between,
)
from daemon.control.robot_model import RobotModel
from daemon.pipeline import ControlPipeline
from daemon.runtime import Daemon
from daemon.sense.input_frame import LiveInputs
from daemon.sense.joystick_guard import JoystickSampleGuard
from protocol.state import StateMessage, decode_state, encode_state

TICK_S = 0.005

# -------------------------------------------------------------------------- config, mapping, guard


def test_the_config_defaults_hold_the_orientation_and_say_their_units() -> None:
    config = Config()
    assert config.control.orientation.source == "held"
    assert config.control.orientation.rotations_gain_rad_s is None
    for name, field in OrientationConfig.model_fields.items():
        assert field.description, name
    with pytest.raises(ValidationError, match="source"):
        Config.model_validate({"control": {"orientation": {"source": "gaze"}}})
    with pytest.raises(ValidationError, match="joystick_gain_rad_s"):
        Config.model_validate({"control": {"orientation": {"joystick_gain_rad_s": 0.0}}})
    joystick = Config.model_validate({"control": {"orientation": {"source": "joystick"}}})
    assert joystick.control.orientation.rotations_gain_rad_s == 0.6


def test_the_rotations_take_the_translation_s_deadband_and_axes_with_their_own_gain() -> None:
    mapping = JoystickMappingConfig(gain_m_s=0.2, deadband=0.1, axes_in_world=("+y", "-x", "+z"))
    rotation = [0.55, -1.0, 0.05]
    omega = joystick_angular_velocity_in_world(rotation, mapping, 0.6)
    shaped = np.array(joystick_velocity_from_floats(rotation, mapping)) / 0.2  # the same shaping
    assert_allclose(omega, 0.6 * shaped)
    assert_allclose(omega, [0.6, 0.3, 0.0])  # device y (-1) -> W -x: +0.6 about x; device x -> W +y


def _guard(rotations: bool) -> JoystickSampleGuard:
    return JoystickSampleGuard(SafetyConfig(), AgeLimits(), deadband=0.08, rotations=rotations)


def _sample(rotation: list[float], t_s: float, deflection: list[float] | None = None) -> JoystickSample:
    return JoystickSample(np.array(deflection or [0.0, 0.0, 0.0]), (), t_s, np.array(rotation))


def test_a_twisted_cap_is_motion_only_where_rotations_drive_the_orientation() -> None:
    driving, ignoring = _guard(rotations=True), _guard(rotations=False)
    for guard in (driving, ignoring):
        guard.update(_sample([0.0, 0.0, 0.0], 0.0), None, 0.0)  # seen at rest: motion may begin
    twisted = _sample([0.0, 0.0, 0.5], 0.01)
    driven, ignored = driving.update(twisted, None, 0.01), ignoring.update(twisted, None, 0.01)
    assert not driven.raw_at_rest and driven.state == "fresh"
    assert_array_equal(driven.rotation_deflection, [0.0, 0.0, 0.5])
    assert ignored.raw_at_rest and ignored.state == "at_rest"
    assert_array_equal(ignored.rotation_deflection, [0.0, 0.0, 0.0])
    # The arm's rest gate: a twist held through an arm gates motion until the cap is let go.
    driving.require_rest()
    gated = driving.update(_sample([0.0, 0.0, 0.5], 0.02, [0.3, 0.0, 0.0]), None, 0.02)
    assert gated.needs_rest and not gated.deflection.any() and not gated.rotation_deflection.any()
    released = driving.update(_sample([0.0, 0.0, 0.0], 0.03), None, 0.03)
    assert not released.needs_rest
    # A twist that stops being refreshed ages like a push, and then needs a rest again.
    driving.update(_sample([0.5, 0.0, 0.0], 0.04), None, 0.04)
    stale = driving.update(None, None, 0.04 + AgeLimits().lost_s + 0.01)
    assert stale.state == "lost" and stale.needs_rest and not stale.rotation_deflection.any()


def test_a_bad_rotation_is_dropped_only_where_rotations_are_read() -> None:
    for rotation, reason in (([math.nan, 0.0, 0.0], "non_finite"), ([0.0, 3.0, 0.0], "out_of_range")):
        driving, ignoring = _guard(rotations=True), _guard(rotations=False)
        assert driving.update(_sample(rotation, 0.0), None, 0.0).dropped[reason] == 1
        assert sum(ignoring.update(_sample(rotation, 0.0), None, 0.0).dropped.values()) == 0


# -------------------------------------------------------------------------- the pipeline, end to end


def _twisting_run(source: str, seconds: float = 2.0) -> tuple[list[StateMessage], RobotTap, ControlPipeline]:
    """Joystick mode, the cap twisted about device z (W +z by the default axes) from 0.1 s on, the
    translation at rest; ``control.orientation.source`` = ``source``."""
    config = mode_config("joystick", control={"mode": "joystick", "orientation": {"source": source}})
    joystick = SettableJoystickSource()
    inputs = LiveInputs(
        SettableBodySource(),
        joystick,
        config.inputs.joystick_mapping,
        config.inputs.body_age_limits,
        config.inputs.joystick_age_limits,
        config.safety,
        config.control.orientation.rotations_gain_rad_s,
    )
    pipeline, recorder = scripted_pipeline(config, inputs)
    joystick.sample = JoystickSample(np.zeros(3), (), 0.0)
    states = [arm(pipeline, 0.0)]
    for k in range(1, int(seconds / TICK_S)):
        t_s = k * TICK_S
        twist = [0.0, 0.0, 1.0] if t_s >= 0.1 else [0.0, 0.0, 0.0]
        joystick.sample = JoystickSample(np.zeros(3), (), t_s, np.array(twist))
        states.append(pipeline.step(t_s))
    return states, recorder, pipeline


def _effector_rotations(recorder: RobotTap, model: RobotModel) -> list[np.ndarray]:
    return [model.effector_pose_and_jacobian(f.positions_rad)[0].rotation for f in recorder.feedback]


def test_with_the_joystick_source_a_twist_turns_the_effector_and_held_it_does_not() -> None:
    turned_states, turned, pipeline = _twisting_run("joystick")
    held_states, held, _ = _twisting_run("held")
    assert all(s.status == "armed" for s in turned_states + held_states)
    turned_rotations = _effector_rotations(turned, pipeline.model)
    held_rotations = _effector_rotations(held, pipeline.model)
    turn = matrix_to_axis_angle(turned_rotations[-1] @ turned_rotations[0].T)
    assert turn[2] > math.radians(10.0) and abs(turn[0]) + abs(turn[1]) < 0.2 * turn[2]  # about +z of W
    assert angle_between(held_rotations[-1], held_rotations[0]) < 1e-6
    # The position stays where it was armed; the caps hold.
    assert_commands_within_caps(turned, pipeline.model, pipeline.config)
    positions = [s.effector_position_in_world for s in turned_states]
    assert np.linalg.norm(np.subtract(positions[-1], positions[0])) < 0.01
    # The state says what turns the orientation, and where to; held says nothing.
    last = turned_states[-1].orientation
    assert last is not None and last.source == "joystick"
    assert_allclose(last.angular_velocity_in_world, [0.0, 0.0, 0.6])  # full twist, the default gain
    desired_turn = matrix_to_axis_angle(quat_to_matrix(last.desired_quat_xyzw) @ turned_rotations[0].T)
    assert_allclose(desired_turn[:2], [0.0, 0.0], atol=1e-3)  # R* turned about W +z only, ahead of
    assert turn[2] < desired_turn[2] <= turn[2] + math.radians(30.0) + 1e-9  # the effector, by <= the lead
    assert all(s.orientation is None for s in held_states)
    assert decode_state(encode_state(turned_states[-1])) == turned_states[-1]


def _trial(document: dict[str, Any]) -> tuple[list[bool], list[StateMessage]]:
    """A simulated trial (the participant of ``apps.participant``, 4 targets) and its published states."""
    with Daemon(Config.model_validate(document), SimulatedClock()) as daemon:
        states: list[StateMessage] = []
        daemon.pipeline.displays.append(states.append)
        asyncio.run(daemon.run(duration_s=90.0, until_trial_done=True))
        trial = daemon.pipeline.task.trial
        assert trial is not None and trial.done
        return [result.reached for result in trial.results], states


@pytest.mark.slow  # a simulated trial of 4 targets (about 25 s of simulated time)
def test_with_the_body_source_the_participant_s_trunk_turns_the_effector_and_every_target_is_reached() -> (
    None
):
    reached, states = _trial(
        {
            "zenoh": {"enabled": False},
            "control": {"mode": "body", "orientation": {"source": "body"}},
            "task": {"sphere_targets": 2},
        }
    )
    assert reached == [True] * 4
    armed = [state for state in states if state.status == "armed"]
    assert armed and all(
        state.orientation is not None and state.orientation.source == "body" for state in armed
    )
    first = quat_to_matrix(armed[0].orientation.desired_quat_xyzw)  # type: ignore[union-attr]
    turns = [angle_between(quat_to_matrix(s.orientation.desired_quat_xyzw), first) for s in armed]  # type: ignore[union-attr]
    assert max(turns) > math.radians(3.0), "the trunk's turns reached the effector's orientation"


def test_with_the_body_turning_the_effector_a_lost_body_stops_joystick_mode() -> None:
    """``source: body`` makes the body an input of every mode, as body boxes do: in joystick mode too,
    arming needs it and a body gone stale starts the controlled stop it starts in body mode."""
    config = mode_config("joystick", control={"mode": "joystick", "orientation": {"source": "body"}})
    standing = RigidPose(np.array([1.4, 0.25, 0.62]), axis_angle_to_matrix([0.0, 0.0, math.pi]))

    def body(t_s: float) -> RigidPose | None:
        return standing if t_s < 0.5 else None  # the tracking ends at 0.5 s

    inputs = ScriptedInputs(config, body, lambda t: np.array([0.0, 0.05, 0.0]) if t > 0.1 else np.zeros(3))
    pipeline, _ = scripted_pipeline(config, inputs)
    early = pipeline.request_arm("test")
    pipeline.step(0.0)  # the body not yet acquired: refused
    assert early.reply is not None and not early.reply.accepted
    assert early.reply.reason is not None and early.reply.reason.startswith("body_")
    for k in range(1, 10):
        pipeline.step(k * TICK_S)
    states = [arm(pipeline, 10 * TICK_S)] + [pipeline.step(k * TICK_S) for k in range(11, 200)]
    stopped = next(s for s in states if s.status != "armed")
    assert stopped.stop_reason == "body_stale" and 0.5 < stopped.t < 0.6
