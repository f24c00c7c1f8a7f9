"""The attach gesture end to end: a fake headset publishes its head pose and its gaze over Zenoh
(``protocol.gaze``), the daemon attaches the link when the gaze rests on the effector, the arm then
follows the head, and the recorded run, gaze included, replays bit for bit.

The gaze adapter itself (both axis conventions, lost tracking, bad payloads) is tested here too,
against a real Zenoh session on loopback.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from kit.failure_helpers import HeadsetRig, LoopRun, wait_in_lockstep
from kit.realtime import wait_until
from kit.zenoh_loopback import loopback_endpoint
from numpy.testing import assert_allclose

from adapters.base import GazeSample, GazeSource
from adapters.hololens.config import HoloLensGazeConfig
from adapters.hololens.gaze import HoloLensGazeSource
from adapters.registry import AdapterContext
from apps.fake_headset import FakeHeadset, zenoh_config
from common.config_base import TransformConfig
from daemon.clock import SimulatedClock
from daemon.replay import read_tape, replay

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # Zenoh sessions

PREFIX = "gazetest/bodylink"
# W_AR yawed 90 deg in W (its x forward is W's y), then offset by (1, 2, 0).
REGISTRATION = TransformConfig(
    position_m=(1.0, 2.0, 0.0), quat_xyzw=(0.0, 0.0, 0.7071067811865476, 0.7071067811865476)
)


@pytest.fixture
def endpoint() -> str:
    return loopback_endpoint()


@pytest.fixture
def gaze(endpoint: str) -> Iterator[tuple[HoloLensGazeSource, FakeHeadset, SimulatedClock]]:
    session: Any = zenoh.open(zenoh_config(listen=[endpoint]))
    clock = SimulatedClock(start_s=50.0)
    context = AdapterContext(now_s=clock.now, key_prefix=PREFIX, zenoh_session=lambda: session)
    source = HoloLensGazeSource(HoloLensGazeConfig(headset_world_in_world=REGISTRATION), context)
    source.open()
    app = FakeHeadset(connect=[endpoint], key_prefix=PREFIX)
    app.open()
    try:
        yield source, app, clock
    finally:
        app.close()
        source.close()
        session.close()


def _received(source: HoloLensGazeSource, publish: Any) -> GazeSample:
    before = source.latest(0.0)
    wait_until(lambda: source.latest(0.0) is not before, "the gaze ray over Zenoh", action=publish)
    sample = source.latest(0.0)
    assert sample is not None
    return sample


@pytest.mark.parametrize("frame", ["unity_left_handed", "right_handed_z_up"])
def test_both_conventions_give_the_same_ray_in_world(gaze: Any, frame: Any) -> None:
    source, app, clock = gaze
    assert isinstance(source, GazeSource)  # the protocol the daemon reads
    assert isinstance(source, HoloLensGazeSource)
    clock.advance(2.0)
    # In the right-handed W_AR: from (0.5, 0, 1.6), looking forward and 45 deg down, length 2.
    sample = _received(
        source, lambda: app.publish_gaze((0.5, 0.0, 1.6), (np.sqrt(2), 0.0, -np.sqrt(2)), frame=frame)
    )
    assert_allclose(sample.origin_in_world, [1.0, 2.5, 1.6], atol=1e-6)  # W_AR's x is W's y
    assert_allclose(sample.direction_in_world, [0.0, np.sqrt(0.5), -np.sqrt(0.5)], atol=1e-6)  # normalised
    assert sample.receive_time_s == 52.0 and source.health(52.0) is None and source.dropped == 0


def test_a_lost_eye_tracker_and_bad_payloads_are_not_rays(gaze: Any, endpoint: str) -> None:
    source, app, _ = gaze
    good = _received(source, lambda: app.publish_gaze((0.0, 0.0, 1.6), (1.0, 0.0, 0.0)))
    wait_until(
        lambda: source.lost_rays > 0,
        "the lost ray",
        action=lambda: app.publish_gaze((0.0, 0.0, 1.6), (0.0, 1.0, 0.0), tracking="lost"),
    )
    assert source.health(0.0) == "tracking_lost" and source.latest(0.0) is good  # not stored
    zero_direction = {
        "t_device_s": 0,
        "frame": "right_handed_z_up",
        "origin": [0, 0, 0],
        "direction": [0, 0, 0],
    }
    payloads = [b'{"schema_version": 1}', json.dumps(zero_direction).encode()]
    session: Any = zenoh.open(zenoh_config(connect=[endpoint]))
    try:
        for count, payload in enumerate(payloads, start=1):
            session.put(f"{PREFIX}/headset/gaze", payload)
            wait_until(lambda n=count: source.dropped >= n, "the bad payload")  # type: ignore[misc]
    finally:
        session.close()
    assert source.last_drop_reason is not None and source.last_drop_reason.startswith("out_of_range")
    assert source.latest(0.0) is good


def test_the_fake_headsets_gaze_attaches_the_link_and_the_run_replays_bit_for_bit(
    endpoint: str, tmp_path: Path
) -> None:
    recording = tmp_path / "gaze.mcap"
    config = HeadsetRig.config(
        endpoint,
        control={"attach": {"start_attached": False, "pointer": "gaze", "dwell_s": 0.3}},
        inputs={"gaze": {"kind": "hololens"}},
        record={"path": str(recording)},
    )
    with LoopRun.start(config) as run, FakeHeadset(connect=[endpoint], key_prefix=HeadsetRig.PREFIX) as app:
        rig = HeadsetRig(app, run)
        rig.path.move_from_s = 1.2  # the head stands still, then moves: the arm follows once attached
        gaze_source = run.pipeline.pointer._gaze  # the tapped adapter the daemon built
        looking = {"at_effector": False}

        def publish_gaze(now_s: float) -> None:
            head = rig.path.position_at(now_s)
            effector = np.array(run.states[-1].effector_position_in_world)
            target = effector if looking["at_effector"] else effector + np.array([0.0, 0.6, 0.0])
            before = gaze_source.latest(0.0)
            app.publish_gaze(head.tolist(), (target - head).tolist())
            wait_in_lockstep(lambda: gaze_source.latest(0.0) is not before, "the gaze ray")

        run.every_tick.append(publish_gaze)
        run.arm_at(0.2)
        run.at(0.6, lambda: looking.update(at_effector=True))
        run.run(1.8)

    armed = run.first(lambda s: s.status == "armed")
    attached = run.first(lambda s: s.attach is not None and s.attach.attached)
    # Armed and detached, looking away: the arm holds still, nothing fills.
    for state in run.between(armed.t, attached.t - 1e-9):
        assert state.attach is not None and not state.attach.attached
        assert not any(state.joint_velocity_command) and "link_detached" in state.reasons
    looking_states = run.between(0.6, attached.t)
    progress = [s.attach.progress for s in looking_states if s.attach is not None]
    assert progress == sorted(progress) and progress[-1] == 1.0 and 0.0 < progress[len(progress) // 2] < 1.0
    assert 0.6 + 0.3 - 0.011 <= attached.t <= 0.6 + 0.3 + 0.011  # the dwell, give or take a tick
    assert attached.attach is not None and attached.attach.pointer == "gaze" and attached.attach.on_effector
    # Attached: the head's motion from 1.2 s carries the arm.
    assert any(any(s.joint_velocity_command) for s in run.between(1.3))
    assert all(s.status == "armed" for s in run.between(armed.t, 1.75))

    tape = read_tape(recording)
    assert any(reads.gaze.sample is not None for reads in tape.ticks), "the gaze was recorded"
    result = replay(tape, robot="recorded")
    assert result.identical, result.first_difference
