"""Attach and detach per task (``control.attach``): the gesture's geometry and dwell, the pointer's
rule, and the pipeline: detached, the arm holds still whatever the body does; a dwell of the gaze on
the effector attaches at a new t0 (no jump); a command or a reached target detaches.

The end-to-end run with a fake headset publishing its gaze over Zenoh is in
``tests/test_attach_headset.py``.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.failure_helpers import LoopRun, loopback_config
from kit.safety_helpers import ScriptedInputs, arm, mode_config, scripted_pipeline
from numpy.testing import assert_allclose

from adapters.base import GazeSample
from common.rotations import RigidPose, axis_angle_to_matrix
from daemon.config.attach import AttachConfig
from daemon.decide.attach import AttachGesture, on_point, ray_to_point
from daemon.pipeline import ControlPipeline
from daemon.sense.pointer import PointerRay, PointerReader

TICK_S = 0.005
ACQUIRED_TICK = 9  # with safety.reacquire_frames 10 and a frame every tick from t = 0
STANDING = RigidPose(np.array([1.4, 0.25, 0.62]), axis_angle_to_matrix([0.0, 0.0, np.pi]))


def _turned(angle_rad: float) -> RigidPose:
    return RigidPose(STANDING.position, STANDING.rotation @ axis_angle_to_matrix([0.0, 0.0, angle_rad]))


class ScriptedGaze:
    """A gaze source whose ray is set by the test (``aim``), received at the time it is asked."""

    def __init__(self) -> None:
        self.origin = np.array([1.4, 0.25, 0.9])
        self.direction: np.ndarray | None = None
        self.health_text: str | None = None
        self.raises = False

    def open(self) -> None: ...

    def close(self) -> None: ...

    def aim(self, point_in_world: np.ndarray | None) -> None:
        if point_in_world is None:
            self.direction = None
            return
        offset = np.asarray(point_in_world, dtype=np.float64) - self.origin
        self.direction = offset / np.linalg.norm(offset)

    def latest(self, now_s: float) -> GazeSample | None:
        if self.raises:
            raise OSError("eye tracker unplugged")
        if self.direction is None:
            return None
        return GazeSample(self.origin.copy(), self.direction.copy(), now_s)

    def health(self, now_s: float) -> str | None:
        return self.health_text


# Geometry ------------------------------------------------------------------------------------------
def test_a_point_on_the_ray_is_at_angle_zero_and_one_behind_is_not_in_front() -> None:
    ray = PointerRay(np.zeros(3), np.array([1.0, 0.0, 0.0]))
    ahead = ray_to_point(ray, np.array([2.0, 0.0, 0.0]))
    assert ahead.angle_rad == 0.0 and ahead.distance_m == 0.0 and ahead.in_front
    behind = ray_to_point(ray, np.array([-2.0, 0.0, 0.0]))
    assert not behind.in_front and on_point(behind, math.pi, 1.0) is False
    # 1 m ahead and 0.1 m aside: atan(0.1) from the origin, 0.1 m from the line.
    aside = ray_to_point(ray, np.array([1.0, 0.1, 0.0]))
    assert aside.angle_rad == pytest.approx(math.atan(0.1)) and aside.distance_m == pytest.approx(0.1)
    assert on_point(aside, math.radians(6.0), 0.05) is True  # 5.7 deg < 6 deg
    assert on_point(aside, math.radians(5.0), 0.05) is False
    assert on_point(aside, math.radians(5.0), 0.1) is True  # within the radius


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1),
    st.floats(0.05, 3.0),
    st.floats(0.0, 0.5),
)
def test_the_angle_and_distance_agree_with_the_triangle(
    direction: tuple[float, ...], along_m: float, across_m: float
) -> None:
    unit = np.array(direction) / np.linalg.norm(direction)
    normal = np.cross(unit, [0.0, 0.0, 1.0] if abs(unit[2]) < 0.9 else [1.0, 0.0, 0.0])
    normal /= np.linalg.norm(normal)
    origin = np.array([0.3, -0.2, 1.0])
    where = ray_to_point(PointerRay(origin, unit), origin + along_m * unit + across_m * normal)
    assert where.in_front
    assert where.distance_m == pytest.approx(across_m, abs=1e-9)
    assert where.angle_rad == pytest.approx(math.atan2(across_m, along_m), abs=1e-9)


# The dwell -----------------------------------------------------------------------------------------
def test_the_dwell_attaches_on_its_last_tick_and_starts_again_when_the_ray_leaves() -> None:
    gesture = AttachGesture(AttachConfig(pointer="head", dwell_s=0.1))
    ray = PointerRay(np.zeros(3), np.array([1.0, 0.0, 0.0]))
    effector, away = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    views = [gesture.update(ray, effector, k * TICK_S, may_attach=True) for k in range(15)]
    assert not any(view.attached_now for view in views)
    views += [gesture.update(ray, effector, k * TICK_S, may_attach=True) for k in range(15, 21)]
    assert [k for k, view in enumerate(views) if view.attached_now] == [20]  # 0.1 s after the first tick on
    assert views[10].progress == pytest.approx(0.5) and views[20].progress == 1.0
    # Off the effector for one tick, or no ray: the dwell starts again.
    assert gesture.update(ray, effector, 0.2, True).progress == 0.0  # a new dwell's first tick
    assert gesture.update(ray, away, 0.205, True).progress == 0.0
    assert gesture.update(ray, effector, 0.21, True).progress == 0.0
    assert gesture.update(None, effector, 0.215, True).angle_rad is None
    assert gesture.update(ray, effector, 0.30, True).progress == 0.0
    # While it may not attach (disarmed, or attached already) it reports, and never fires.
    idle = [gesture.update(ray, effector, 1.0 + k * TICK_S, may_attach=False) for k in range(40)]
    assert all(view.on_effector and view.progress == 0.0 and not view.attached_now for view in idle)


# The pointer's rule ----------------------------------------------------------------------------------
def test_the_head_points_along_the_body_frames_x_axis() -> None:
    ray = PointerReader("head", None, 0.2).read(0.0, _turned(0.3))
    assert ray is not None
    assert_allclose(ray.direction_in_world, _turned(0.3).rotation[:, 0])
    assert PointerReader("head", None, 0.2).read(0.0, None) is None
    assert PointerReader("none", None, 0.2).read(0.0, STANDING) is None


def test_a_gaze_ray_is_used_only_while_fresh_healthy_finite_and_unit() -> None:
    gaze = ScriptedGaze()
    gaze.aim(np.array([0.5, 0.0, 0.4]))
    reader = PointerReader("gaze", gaze, max_age_s=0.2)
    assert reader.read(1.0, None) is not None
    fresh = gaze.latest(1.0)
    assert fresh is not None
    gaze.latest = lambda now_s: fresh  # type: ignore[method-assign]  # the ray stops coming
    assert reader.read(1.2, None) is not None and reader.read(1.21, None) is None  # older than 0.2 s
    gaze.latest = lambda now_s: GazeSample(fresh.origin_in_world, 2.0 * fresh.direction_in_world, now_s)  # type: ignore[method-assign]
    assert reader.read(2.0, None) is None and reader.rejected == 1
    gaze.latest = lambda now_s: GazeSample(np.array([np.nan, 0.0, 0.0]), fresh.direction_in_world, now_s)  # type: ignore[method-assign]
    assert reader.read(2.0, None) is None and reader.rejected == 2
    del gaze.latest  # back to the scripted ray
    gaze.health_text = "tracking_lost"
    assert reader.read(3.0, None) is None
    gaze.health_text, gaze.raises = None, True
    assert reader.read(3.0, None) is None and reader.source_errors == 1
    with pytest.raises(ValueError, match="gaze source"):
        PointerReader("gaze", None, 0.2)


# The pipeline ------------------------------------------------------------------------------------------
def _detached_pipeline(gaze: ScriptedGaze, **attach: object) -> tuple[ControlPipeline, ScriptedInputs]:
    """Body mode, the link detached at the start, a gaze pointer on ``gaze`` with a 0.2 s dwell."""
    attach_config = {"start_attached": False, "pointer": "gaze", "dwell_s": 0.2, **attach}
    config = mode_config(
        "body", control={"mode": "body", "attach": attach_config}, inputs={"gaze": {"kind": "hololens"}}
    )
    inputs = ScriptedInputs(config, lambda t: STANDING)
    pointer = PointerReader("gaze", gaze, config.control.attach.pointer_max_age_s)
    pipeline, _ = scripted_pipeline(config, inputs, pointer=pointer)
    return pipeline, inputs


def test_detached_the_arm_holds_still_and_the_gaze_dwell_attaches_without_a_jump() -> None:
    gaze = ScriptedGaze()
    pipeline, inputs = _detached_pipeline(gaze)
    for k in range(ACQUIRED_TICK + 1):
        pipeline.step(k * TICK_S)
    k = ACQUIRED_TICK + 1
    state = arm(pipeline, k * TICK_S)
    assert state.attach is not None and not state.attach.attached and state.attach.pointer == "gaze"
    # The body turns: detached, nothing moves.
    inputs.body_script = lambda t: _turned(0.2)
    begin = k + 1
    for k in range(begin, begin + 59):
        state = pipeline.step(k * TICK_S)
        assert not any(state.joint_velocity_command) and "link_detached" in state.reasons
        assert state.attach is not None and state.attach.progress == 0.0  # not looking at the arm
    effector = np.array(state.effector_position_in_world)
    # Looking at the effector for 0.2 s: the progress fills, then the link attaches at the effector.
    gaze.aim(effector)
    progress = []
    begin = k + 1
    for k in range(begin, begin + 59):
        state = pipeline.step(k * TICK_S)
        assert state.attach is not None
        progress.append(state.attach.progress)
        if state.attach.attached:
            break
    assert (
        state.attach is not None
        and state.attach.attached
        and progress[-1] == 1.0
        and progress == sorted(progress)
    )
    assert len(progress) == 41  # 0.2 s at 5 ms: the first tick on, then 40 more
    assert_allclose(state.desired_position_in_world, effector, atol=1e-9)  # a new t0 at the effector
    # Attached, the body's turn back now carries the point (body mode, the link shaped at the attach).
    gaze.aim(None)
    inputs.body_script = lambda t: STANDING
    state = pipeline.step((k + 1) * TICK_S)
    assert "link_detached" not in state.reasons
    assert np.linalg.norm(np.array(state.desired_position_in_world) - effector) > 0.05
    # A detach command: the arm holds still again, and a new dwell is needed.
    request = pipeline.commands.submit("detach", None, "test")
    state = pipeline.step((k + 2) * TICK_S)
    assert request.reply is not None and request.reply.accepted
    assert state.attach is not None and not state.attach.attached and "link_detached" in state.reasons


def test_an_attach_command_attaches_and_a_reached_target_detaches() -> None:
    gaze = ScriptedGaze()
    pipeline, _ = _detached_pipeline(gaze, detach_on_target=True)
    for k in range(ACQUIRED_TICK + 1):
        pipeline.step(k * TICK_S)
    arm(pipeline, (ACQUIRED_TICK + 1) * TICK_S)
    request = pipeline.commands.submit("attach", None, "test")
    state = pipeline.step((ACQUIRED_TICK + 2) * TICK_S)
    assert request.reply is not None and request.reply.accepted and state.attach is not None
    assert state.attach.attached
    for callback in pipeline.on_target_reached:  # what the task's reached target calls
        callback(None)  # type: ignore[arg-type]
    state = pipeline.step((ACQUIRED_TICK + 3) * TICK_S)
    assert state.attach is not None and not state.attach.attached


@pytest.mark.slow  # 15 s of a simulated trial
def test_the_simulated_participant_attaches_by_gaze_for_every_target() -> None:
    """The loopback daemon with one attach per target (``detach_on_target``): the simulated participant
    looks at the arm to attach, reaches the target, and the link lets go; every target is reached."""
    config = loopback_config(
        "dual",
        control={
            "attach": {"start_attached": False, "detach_on_target": True, "pointer": "gaze", "dwell_s": 0.5}
        },
        inputs={"gaze": {"kind": "simulated"}},
        simulated_operator={"arm_after_s": 0.3},
        task={"sphere_targets": 1},  # one sphere point, then the centre
    )
    with LoopRun.start(config) as run:
        run.run(15.0)
    trial = run.pipeline.trial
    assert trial is not None and [result.reached for result in trial.results] == [True, True]
    last_reached_s = trial.results[-1].reached_s
    assert last_reached_s is not None
    attached = [
        state.attach.attached
        for state in run.states
        if state.attach is not None and state.status == "armed" and state.t <= last_reached_s
    ]
    attaches = sum(1 for before, now in itertools.pairwise(attached) if now and not before)
    detaches = sum(1 for before, now in itertools.pairwise(attached) if before and not now)
    # One attach per target (the first from the detached start), each let go in the tick that reached it.
    assert attached[0] is False and attaches == 2 and detaches == 2 and attached[-1] is False
