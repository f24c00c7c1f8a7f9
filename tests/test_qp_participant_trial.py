"""A loopback trial of the simulated participant with a keep-out box attached to its thorax, the
straight path to a target through the box (issue 12's first "Must show").

The participant drives the joystick as in the paper's joystick trials (its thorax sways, and the box
with it); the targets are the paper's (a center and points on a 15 cm sphere, here 2 of them, each
followed by the center). The box is a thin plate in the thorax's frame E_H, placed across the middle
of the straight path from the center to the first sphere point, so that the effector meets it on the
way out and on the way back; the arm points are a small gripper's (1.5 cm at the effector), so that
the plate grown by them leaves the targets reachable by going along its faces. On every tick, from the
state stream alone (the boxes and arm points it publishes as ``keep_out``), no arm point's sphere is
inside the box; and every target is reached.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from kit.safety_helpers import published_clearance

from common.rotations import RigidPose
from daemon.clock import SimulatedClock
from daemon.config.models import Config
from daemon.control.robot_model import RobotModel
from daemon.runtime import Daemon
from daemon.task.targets import trial_targets
from protocol.state import StateMessage

pytestmark = pytest.mark.slow  # a simulated trial of 4 targets (about 25 s of simulated time)

SPHERE_TARGETS = 2
PLATE_HALF_EXTENTS_M = np.array([0.008, 0.04, 0.005])  # thin along E_H's z: a shelf across the path
ARM_POINTS = [
    {"frame": "end_effector_link", "radius_m": 0.015},
    {"frame": "spherical_wrist_2_link", "radius_m": 0.03},
    {"frame": "forearm_link", "radius_m": 0.04},
]
PENETRATION_M = 1e-4  # the discrete damper against a moving face: a few 1e-5 m at most here


def _document(mode: str, **control: object) -> dict[str, object]:
    return {
        "zenoh": {"enabled": False},
        "control": {"mode": mode, **control},
        "task": {"sphere_targets": SPHERE_TARGETS},
    }


def _thorax_at_start() -> RigidPose:
    """Where the simulated participant stands before the trial (its seeded stance and sway)."""
    states: list[StateMessage] = []
    with Daemon(Config.model_validate(_document("joystick")), SimulatedClock()) as daemon:
        daemon.pipeline.displays.append(states.append)
        for k in range(100):
            daemon.tick(k * 0.005)
    shown = next(s.body_pose_in_world for s in reversed(states) if s.body_pose_in_world is not None)
    return RigidPose.from_position_quat(np.array(shown.position), np.array(shown.quat_xyzw))


def _segment_crosses_box(start: np.ndarray, end: np.ndarray, centre: np.ndarray, half: np.ndarray) -> bool:
    """Whether the segment start -> end (in the box's frame) passes through the box (slab test)."""
    direction = end - start
    with np.errstate(divide="ignore", invalid="ignore"):
        t_low = (centre - half - start) / direction
        t_high = (centre + half - start) / direction
    entering = np.nanmax(np.minimum(t_low, t_high))
    leaving = np.nanmin(np.maximum(t_low, t_high))
    return bool(entering <= leaving and leaving >= 0.0 and entering <= 1.0)


def test_a_participant_trial_goes_around_the_thorax_box_and_reaches_every_target() -> None:
    model = RobotModel("gen3")
    start = model.effector_pose(model.start_joint_positions_rad).position
    targets = trial_targets(start, 0.15, SPHERE_TARGETS)
    thorax = _thorax_at_start()
    # The plate across the middle of the path to the first sphere point, in E_H.
    centre_in_body = thorax.inverse().transform_point((start + targets[0]) / 2.0)
    plate = {
        "min_m": (centre_in_body - PLATE_HALF_EXTENTS_M).tolist(),
        "max_m": (centre_in_body + PLATE_HALF_EXTENTS_M).tolist(),
    }
    # Its straight path crosses the box itself (not only the box grown by the arm points).
    assert _segment_crosses_box(
        thorax.inverse().transform_point(start),
        thorax.inverse().transform_point(targets[0]),
        centre_in_body,
        PLATE_HALF_EXTENTS_M,
    )
    config = Config.model_validate(
        _document(
            "joystick",
            solver="qp",
            qp={"time_limit_s": 0.05, "body_boxes": [plate], "arm_points": ARM_POINTS},
        )
    )
    states: list[StateMessage] = []
    with Daemon(config, SimulatedClock()) as daemon:
        daemon.pipeline.displays.append(states.append)
        asyncio.run(daemon.run(duration_s=90.0, until_trial_done=True))
        trial = daemon.pipeline.task.trial
        assert trial is not None and trial.done
        np.testing.assert_allclose(trial.targets_in_world, targets, atol=1e-9)  # the targets placed above
        results = trial.results
    armed = [state for state in states if state.status == "armed"]
    assert armed and {state.stop_reason for state in states} <= {None, "run_ended"}
    # The body box is shown from the first tick the thorax is seen (before, nothing places it).
    first_seen = next(k for k, state in enumerate(states) if state.body_pose_in_world is not None)
    assert first_seen < len(states) - len(armed)
    clearances = []
    for state in states[first_seen:]:
        assert state.keep_out is not None
        (box,) = state.keep_out.boxes
        assert box.kind == "body"
        assert len(state.keep_out.arm_points) == len(ARM_POINTS)
        clearances.append(published_clearance(state))
    assert min(clearances) > -PENETRATION_M  # never inside, on any tick
    assert min(clearances) < 0.002  # the plate was in the way: the effector went along its face
    assert [result.reached for result in results] == [True] * (2 * SPHERE_TARGETS)
