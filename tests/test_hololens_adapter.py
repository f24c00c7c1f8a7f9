"""The HoloLens adapter end to end over real Zenoh, against the fake headset; and the message codec.

Two Zenoh sessions in this process, peer mode, no scouting: the daemon's listens on a free
loopback port, the fake headset connects to it. Network waits poll with a short bounded timeout.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from kit.realtime import wait_until
from kit.zenoh_loopback import loopback_endpoint
from numpy.testing import assert_allclose
from pydantic import ValidationError

from adapters.base import BodyPoseSource, PoseSample
from adapters.hololens.config import HoloLensConfig
from adapters.hololens.subscriber import HoloLensBodySource, create
from adapters.registry import AdapterContext
from apps.fake_headset import FakeHeadset, zenoh_config
from common.config_base import TransformConfig
from common.rotations import QUAT_NORM_LIMIT, quat_to_matrix
from daemon.clock import SimulatedClock
from daemon.config.safety import AgeLimits, SafetyConfig
from daemon.sense.body_guard import BodySampleGuard
from protocol.codec import MAX_PAYLOAD_BYTES
from protocol.headset import (
    HeadsetCodecError,
    HeadsetPoseMessage,
    decode_headset_pose,
    encode_headset_pose,
    headset_pose_schema,
)

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # Zenoh sessions

zenoh = pytest.importorskip("zenoh")


def yaw_quat(angle_deg: float) -> tuple[float, float, float, float]:
    half = math.radians(angle_deg) / 2.0
    return (0.0, 0.0, math.sin(half), math.cos(half))


def valid_payload(**overrides: Any) -> dict[str, Any]:
    message: dict[str, Any] = {
        "schema_version": 1,
        "t_device_s": 12.5,
        "frame": "right_handed_z_up",
        "position": [0.1, 0.2, 1.6],
        "quat_xyzw": [0.0, 0.0, 0.0, 1.0],
    }
    message.update(overrides)
    return message


REGISTRATION = TransformConfig(position_m=(1.0, 2.0, 0.0), quat_xyzw=yaw_quat(90.0))


@pytest.fixture
def clock() -> SimulatedClock:
    return SimulatedClock(start_s=100.0)


@pytest.fixture
def endpoint() -> str:
    return loopback_endpoint()


@pytest.fixture
def daemon_session(endpoint: str) -> Iterator[Any]:
    session = zenoh.open(zenoh_config(listen=[endpoint]))
    yield session
    session.close()


@pytest.fixture
def source(daemon_session: Any, clock: SimulatedClock) -> Iterator[HoloLensBodySource]:
    context = AdapterContext(
        now_s=clock.now, key_prefix="test/bodylink", zenoh_session=lambda: daemon_session
    )
    adapter = create(HoloLensConfig(headset_world_in_world=REGISTRATION), context)
    adapter.open()
    yield adapter
    adapter.close()


@pytest.fixture
def headset(endpoint: str, source: HoloLensBodySource) -> Iterator[FakeHeadset]:
    app = FakeHeadset(connect=[endpoint], key_prefix="test/bodylink")
    app.open()
    wait_until(lambda: source.health(0.0) != "no_headset", "the headset over Zenoh")
    yield app
    app.close()


def publish_until_received(source: HoloLensBodySource, publish: Callable[[], object]) -> PoseSample:
    before = source.received
    wait_until(lambda: source.received > before, "the pose over Zenoh", action=publish)
    sample = source.latest(0.0)
    assert sample is not None
    return sample


# -- over Zenoh ----------------------------------------------------------------------------------


def test_is_a_body_pose_source(source: HoloLensBodySource) -> None:
    assert isinstance(source, BodyPoseSource)
    assert source.latest(0.0) is None
    assert source.health(0.0) == "no_headset"


@pytest.mark.parametrize("frame", ["unity_left_handed", "right_handed_z_up"])
def test_both_conventions_give_the_same_pose_in_world(
    source: HoloLensBodySource, headset: FakeHeadset, clock: SimulatedClock, frame: Any
) -> None:
    clock.advance(1.5)
    position_head = (0.5, -0.25, 1.6)  # in the right-handed W_AR
    sample = publish_until_received(
        source, lambda: headset.publish_pose(position_head, yaw_quat(30.0), frame=frame)
    )
    # Registration: W_AR yawed 90 deg in W, then offset by (1, 2, 0).
    assert_allclose(sample.position_in_world, [1.0 + 0.25, 2.0 + 0.5, 1.6], atol=1e-9)
    assert_allclose(quat_to_matrix(sample.quat_xyzw), quat_to_matrix(yaw_quat(120.0)), atol=1e-9)
    assert sample.receive_time_s == 101.5  # the daemon's clock, not the headset's
    assert sample.device_time_s is not None and sample.device_time_s != sample.receive_time_s
    assert sample.frame_number is not None and sample.frame_number >= 1
    assert source.health(clock.now()) is None
    assert source.dropped == 0


def test_liveliness_tracks_the_headset_app(source: HoloLensBodySource, endpoint: str) -> None:
    assert source.health(0.0) == "no_headset"
    with FakeHeadset(connect=[endpoint], key_prefix="test/bodylink"):
        wait_until(lambda: source.health(0.0) is None, "the headset over Zenoh")
        assert source.headset_connected
    wait_until(lambda: source.health(0.0) == "no_headset", "the headset gone")
    assert not source.headset_connected


def test_bad_payloads_are_dropped_and_counted(source: HoloLensBodySource, headset: FakeHeadset) -> None:
    nan_payload = json.dumps(valid_payload(position=[float("nan"), 0.0, 0.0])).encode()
    assert b"NaN" in nan_payload
    oversized = json.dumps(valid_payload()).encode() + b" " * MAX_PAYLOAD_BYTES  # valid JSON, too big
    for payload in (b"{not json", nan_payload, oversized):
        headset.publish_raw(payload)
    wait_until(lambda: source.dropped >= 3, "3 drops")
    assert source.dropped == 3
    assert source.last_drop_reason == "oversized"  # the newest drop's reason (the oversized one)
    assert source.latest(0.0) is None  # nothing of them got through
    sample = publish_until_received(source, lambda: headset.publish_raw(json.dumps(valid_payload()).encode()))
    assert np.all(np.isfinite(sample.position_in_world))
    assert source.dropped == 3


def test_relocalization_is_reported(
    source: HoloLensBodySource, headset: FakeHeadset, clock: SimulatedClock
) -> None:
    def publish(count: int) -> Callable[[], object]:
        return lambda: headset.publish_pose((0.0, 0.0, 1.6), yaw_quat(0.0), relocalization_count=count)

    publish_until_received(source, publish(0))
    assert source.health(clock.now()) is None
    clock.advance(1.0)
    publish_until_received(source, publish(1))
    assert source.relocalizations == 1
    assert source.health(clock.now()) == "relocalized"
    clock.advance(2.5)  # past relocalized_report_s: the daemon has had its chance to react
    assert source.health(clock.now()) is None
    assert source.relocalizations == 1


def test_lost_tracking_is_reported_and_not_used(source: HoloLensBodySource, headset: FakeHeadset) -> None:
    tracked = publish_until_received(source, lambda: headset.publish_pose((0.0, 0.0, 1.6), yaw_quat(0.0)))
    wait_until(
        lambda: source.health(0.0) == "tracking_lost",
        "the lost tracking",
        action=lambda: headset.publish_pose((5.0, 5.0, 5.0), yaw_quat(90.0), tracking="lost"),
    )
    assert source.latest(0.0) is tracked
    assert source.lost_poses >= 1


# -- without the network: codec, validation, world changes -------------------------------------


@pytest.fixture
def offline(clock: SimulatedClock) -> HoloLensBodySource:
    return HoloLensBodySource(HoloLensConfig(), AdapterContext(now_s=clock.now))


def test_the_headset_quaternion_is_judged_by_the_rule_every_source_goes_through(
    offline: HoloLensBodySource,
) -> None:
    """The adapter drops only what is no rotation at all (beyond QUAT_NORM_LIMIT, ``not_unit``) and hands
    the rest on with its norm; the body guard, the one judge of every pose source, takes a nearly unit
    quaternion (normalised) and rejects one beyond ``safety.quat_norm_tolerance``."""
    near = json.dumps(valid_payload(quat_xyzw=[0.0, 0.0, 0.0, 1.005])).encode()
    off = json.dumps(valid_payload(quat_xyzw=[0.0, 0.0, 0.0, 1.02])).encode()
    far = json.dumps(valid_payload(quat_xyzw=[0.0, 0.0, 0.0, 1.0 + 2 * QUAT_NORM_LIMIT])).encode()
    guard = BodySampleGuard(SafetyConfig(reacquire_frames=1), AgeLimits())
    assert offline.handle_payload(near, 1.0)
    sample = offline.latest(1.0)
    assert sample is not None
    assert_allclose(np.linalg.norm(sample.quat_xyzw), 1.005, atol=1e-12)  # the headset's own norm
    accepted = guard.update(sample, 1.0)
    assert accepted.sample is not None
    assert_allclose(np.linalg.norm(accepted.sample.quat_xyzw), 1.0, atol=1e-12)
    assert offline.handle_payload(off, 1.01)
    sample = offline.latest(1.01)
    assert sample is not None
    assert guard.update(sample, 1.01).last_rejection == "quat_norm"
    assert not offline.handle_payload(far, 2.0)
    assert offline.dropped == 1 and offline.received == 2
    assert offline.last_drop_reason is not None and offline.last_drop_reason.startswith("not_unit")


def test_anchor_id_change_and_messages_without_world_info(offline: HoloLensBodySource) -> None:
    assert offline.handle_payload(json.dumps(valid_payload(world_anchor_id="a")).encode(), 1.0)
    assert offline.handle_payload(json.dumps(valid_payload()).encode(), 1.1)  # says nothing: no change
    assert offline.relocalizations == 0
    assert offline.handle_payload(json.dumps(valid_payload(world_anchor_id="b")).encode(), 1.2)
    assert offline.relocalizations == 1


def test_open_without_zenoh_session_is_an_init_error(clock: SimulatedClock) -> None:
    from adapters.base import AdapterInitError

    adapter = HoloLensBodySource(HoloLensConfig(), AdapterContext(now_s=clock.now, zenoh_session=None))
    with pytest.raises(AdapterInitError, match="zenoh"):
        adapter.open()


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"[]",
        b"\xff\xfe",
        json.dumps(valid_payload(schema_version=2)).encode(),
        json.dumps(valid_payload(frame="unity")).encode(),
        json.dumps(valid_payload(extra_field=1)).encode(),
        json.dumps(valid_payload(position=[0.0, 0.0])).encode(),
        json.dumps(valid_payload(position=["0.1", 0.0, 0.0])).encode(),  # strict: a string is not a number
        json.dumps(valid_payload(position=[True, False, True])).encode(),  # nor is a bool
        json.dumps(valid_payload(schema_version=True)).encode(),
        json.dumps(valid_payload(position=[1e9, 0.0, 0.0])).encode(),
        json.dumps(valid_payload(quat_xyzw=[0.0, 0.0, 0.0, float("inf")])).encode(),
        json.dumps(valid_payload(tracking="great")).encode(),
        b" " * (MAX_PAYLOAD_BYTES + 1),
    ],
)
def test_decode_raises_only_the_codec_error(payload: bytes) -> None:
    with pytest.raises(HeadsetCodecError):
        decode_headset_pose(payload)


def test_codec_round_trip_and_schema() -> None:
    message = HeadsetPoseMessage(
        t_device_s=3.25,
        frame="unity_left_handed",
        position=(0.1, 1.6, 0.3),
        quat_xyzw=(0.0, 0.0, 0.0, 1.0),
        tracking="limited",
        world_anchor_id="anchor-1",
        relocalization_count=2,
    )
    assert decode_headset_pose(encode_headset_pose(message)) == message
    with pytest.raises(ValidationError):
        HeadsetPoseMessage.model_validate(valid_payload(position=[float("nan"), 0.0, 0.0]))
    schema = headset_pose_schema()
    assert schema["additionalProperties"] is False
    assert set(schema["required"]) == {"t_device_s", "frame", "position", "quat_xyzw"}
    assert schema["properties"]["frame"]["enum"] == ["unity_left_handed", "right_handed_z_up"]
    json.dumps(schema)  # plain JSON, printable by `bodylink schema`


def test_config_rejects_a_non_unit_registration_quaternion() -> None:
    with pytest.raises(ValidationError):
        HoloLensConfig.model_validate({"headset_world_in_world": {"quat_xyzw": [0.0, 0.0, 0.0, 2.0]}})
    with pytest.raises(ValidationError):
        HoloLensConfig.model_validate({"kind": "hololens", "typo": 1})
    assert HoloLensConfig.model_validate({"kind": "hololens"}).tracked_frame_in_head is None
