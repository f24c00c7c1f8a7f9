"""The NatNet body-pose adapter against the fake Motive server, over real UDP on 127.0.0.1."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from kit.realtime import wait_until
from pydantic import ValidationError

from adapters.base import BodyPoseSource
from adapters.natnet.client import NatNetBodySource, create
from adapters.natnet.config import NatNetConfig
from adapters.natnet.fake_motive import FakeMotiveServer, FakeRigidBody
from adapters.natnet.packets import (
    FrameOfData,
    MessageId,
    ModelDef,
    NatNetVersion,
    RigidBodyData,
    RigidBodyDescription,
    encode_frame_of_data,
    encode_model_def,
    encode_packet,
)
from adapters.natnet.transport import multicast_membership
from adapters.registry import AdapterContext
from common.rotations import axis_angle_to_matrix, quat_to_matrix
from daemon.clock import SimulatedClock

pytestmark = pytest.mark.realtime  # a fake Motive over UDP, every delivery waited for in wall time

VERSIONS = (NatNetVersion(3, 1), NatNetVersion(4, 0), NatNetVersion(4, 1))


def _f32(value: float) -> float:
    """A value as it survives the f32 wire format."""
    return float(np.float32(value))


def _vec3(x: float, y: float, z: float) -> tuple[float, float, float]:
    return (_f32(x), _f32(y), _f32(z))


def _quat(x: float, y: float, z: float, w: float) -> tuple[float, float, float, float]:
    return (_f32(x), _f32(y), _f32(z), _f32(w))


TURN_ABOUT_UP = _quat(0.0, math.sin(math.pi / 6), 0.0, math.cos(math.pi / 6))  # 60 deg about Motive's Y
THORAX = FakeRigidBody(1, "thorax", _vec3(0.25, 1.5, -0.75), TURN_ABOUT_UP)
WAND = FakeRigidBody(2, "wand", _vec3(-1.0, 0.5, 2.0), _quat(0.6, 0.0, 0.0, 0.8))


@pytest.fixture(params=VERSIONS, ids=str)
def server(request: pytest.FixtureRequest) -> Iterator[FakeMotiveServer]:
    motive = FakeMotiveServer(request.param).start()
    motive.set_body(THORAX)
    motive.set_body(WAND)
    yield motive
    motive.stop()


@pytest.fixture
def clock() -> SimulatedClock:
    """The daemon clock, moved by hand: receive stamps are exact and staleness is deterministic."""
    return SimulatedClock(100.0)


@pytest.fixture
def make_source(server: FakeMotiveServer, clock: SimulatedClock) -> Iterator[Callable[..., NatNetBodySource]]:
    sources: list[NatNetBodySource] = []

    def make(**overrides: object) -> NatNetBodySource:
        settings: dict[str, object] = {"rigid_body_name": "thorax", "command_port": server.command_port}
        settings.update(overrides)
        source = create(NatNetConfig.model_validate(settings), AdapterContext(now_s=clock.now))
        source.open()
        sources.append(source)
        wait_until(lambda: source.model_def is not None, "the SERVERINFO + MODELDEF handshake")
        return source

    yield make
    for source in sources:
        source.close()


def deliver(source: NatNetBodySource, server: FakeMotiveServer, **frame_flags: bool) -> FrameOfData:
    """Send one frame and wait until the adapter has decoded it."""
    before = source.frames_received
    frame = server.send_frame(**frame_flags)
    wait_until(lambda: source.frames_received > before, "the frame")
    return frame


def expected_pose(body: FakeRigidBody) -> tuple[np.ndarray, np.ndarray]:
    x, y, z = body.position_m
    qx, qy, qz, qw = body.quat_xyzw
    return np.array([x, -z, y]), np.array([qx, -qz, qy, qw])


def test_pose_arrives_exactly_in_z_up(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    source = make_source()
    assert source.server_info is not None and source.server_info.natnet_version == server.natnet_version
    clock.advance_to(123.25)
    frame = deliver(source, server)
    sample = source.latest(clock.now())
    assert sample is not None
    position, quat = expected_pose(THORAX)
    np.testing.assert_array_equal(sample.position_in_world, position)
    np.testing.assert_array_equal(sample.quat_xyzw, quat)
    # A turn about Motive's up axis is a turn about the world's z.
    np.testing.assert_allclose(
        quat_to_matrix(sample.quat_xyzw), axis_angle_to_matrix([0.0, 0.0, math.pi / 3]), atol=1e-6
    )
    assert sample.receive_time_s == 123.25
    assert sample.device_time_s == frame.timestamp_s
    assert sample.frame_number == frame.frame_number
    assert source.health(clock.now()) is None


def test_selection_by_id(server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource]) -> None:
    source = make_source(rigid_body_name=None, rigid_body_id=2)
    deliver(source, server)
    sample = source.latest(0.0)
    assert sample is not None
    np.testing.assert_array_equal(sample.position_in_world, expected_pose(WAND)[0])


def test_unknown_name(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    source = make_source(rigid_body_name="nobody")
    deliver(source, server)
    assert source.latest(clock.now()) is None
    assert source.health(clock.now()) == "unknown_body"


def test_occluded_body_gives_no_sample(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    server.update_body(1, tracking_valid=False)
    source = make_source()
    deliver(source, server)
    assert source.latest(clock.now()) is None
    assert source.health(clock.now()) == "occluded"

    server.update_body(1, tracking_valid=True)
    tracked = deliver(source, server)
    assert source.health(clock.now()) is None

    server.update_body(1, tracking_valid=False, position_m=(9.0, 9.0, 9.0))
    deliver(source, server)
    sample = source.latest(clock.now())
    assert sample is not None and sample.frame_number == tracked.frame_number  # nothing new
    assert source.health(clock.now()) == "occluded"
    assert source.samples_received == 1


def test_body_missing_from_the_frame(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    server.update_body(1, in_frame=False)
    source = make_source()
    deliver(source, server)
    assert source.latest(clock.now()) is None
    assert source.health(clock.now()) == "missing"


def test_truncated_and_garbage_packets_are_dropped_and_counted(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    source = make_source()
    assert source.last_drop_reason is None
    good = encode_packet(
        MessageId.FRAMEOFDATA, encode_frame_of_data(server.next_frame(), server.natnet_version)
    )
    bad = [
        good[: len(good) // 2],  # truncated: the header announces more than arrived
        good[:4] + bytes(len(good) - 4),  # right length, nonsense inside
        encode_packet(MessageId.FRAMEOFDATA, b"\xff" * 64),  # garbage payload with a valid header
        b"not natnet at all",  # unknown message id
    ]
    for datagram in bad:
        server.send_raw(datagram)
    wait_until(lambda: source.packets_dropped == len(bad), "the bad packets dropped")
    assert source.counters()["dropped_malformed"] == len(bad)
    assert source.last_drop_reason == "malformed"
    assert source.latest(clock.now()) is None

    frame = deliver(source, server)  # the reader thread lives on
    sample = source.latest(clock.now())
    assert sample is not None and sample.frame_number == frame.frame_number
    assert source.frames_received == 1


def test_tracked_models_changed_re_resolves_the_name(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    source = make_source()
    before = deliver(source, server)
    # In Motive, "thorax" is re-created with id 7 and id 1 becomes another body.
    server.set_body(FakeRigidBody(1, "old", (5.0, 5.0, 5.0)))
    moved = FakeRigidBody(7, "thorax", _vec3(0.5, 1.0, 0.125))
    server.set_body(moved)
    deliver(source, server, tracked_models_changed=True)
    sample = source.latest(clock.now())
    assert sample is not None and sample.frame_number == before.frame_number  # nothing from the stale id
    assert server.wait_for_requests(MessageId.REQUEST_MODELDEF, 2)
    wait_until(
        lambda: source.model_def is not None and "old" in source.model_def.rigid_body_ids_by_name(),
        "the new model definitions",
    )
    deliver(source, server)
    sample = source.latest(clock.now())
    assert sample is not None
    np.testing.assert_array_equal(sample.position_in_world, expected_pose(moved)[0])


def test_registration_transform(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource]
) -> None:
    half = math.pi / 4  # Motive's frame turned 90 deg about the world's z, shifted by (1, 2, 0.5) m
    registration = {"position_m": (1.0, 2.0, 0.5), "quat_xyzw": (0.0, 0.0, math.sin(half), math.cos(half))}
    source = make_source(motive_in_world=registration)
    deliver(source, server)
    sample = source.latest(0.0)
    assert sample is not None
    position_zup, quat_zup = expected_pose(THORAX)
    turn = axis_angle_to_matrix([0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(sample.position_in_world, turn @ position_zup + [1.0, 2.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(sample.quat_xyzw), turn @ quat_to_matrix(quat_zup), atol=1e-12)


def test_health_follows_the_stream(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    source = make_source(frame_timeout_s=0.2)
    assert source.health(clock.now()) == "no_frames"
    deliver(source, server)
    assert source.health(clock.now()) is None
    clock.advance(0.25)
    assert source.health(clock.now()) == "no_frames"


def test_streaming_and_prompt_close(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource]
) -> None:
    source = make_source()
    server.start_streaming(500.0)
    wait_until(lambda: source.samples_received >= 5, "5 samples")
    server.stop_streaming()
    started = time.monotonic()
    source.close()
    assert time.monotonic() - started < 1.0
    assert source.health(0.0) == "closed"
    source.close()  # idempotent
    assert server.wait_for_requests(MessageId.DISCONNECT)


def test_forced_protocol_version(
    server: FakeMotiveServer, make_source: Callable[..., NatNetBodySource]
) -> None:
    version = server.natnet_version
    source = make_source(protocol_version=f"{version.major}.{version.minor}")
    deliver(source, server)
    assert source.latest(0.0) is not None


def test_no_server(clock: SimulatedClock) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # a port where nobody answers
        probe.bind(("127.0.0.1", 0))
        probe.settimeout(5.0)  # the first NAT_CONNECT comes at once; a loaded machine may delay it
        port = probe.getsockname()[1]
        source = create(NatNetConfig(rigid_body_id=1, command_port=port), AdapterContext(now_s=clock.now))
        assert source.health(clock.now()) == "closed"
        source.open()
        try:
            assert probe.recv(2048)[:2] == b"\x00\x00"  # it does try: a NAT_CONNECT arrives
            assert source.health(clock.now()) == "no_server"
        finally:
            source.close()


def test_datagram_checks_without_network(clock: SimulatedClock) -> None:
    source = NatNetBodySource(NatNetConfig(rigid_body_id=1, protocol_version="4.1"), clock.now)
    # Even a configured id is used only once the session's model definitions define it.
    model_def = encode_model_def(ModelDef((RigidBodyDescription("thorax", 1),)), NatNetVersion(4, 1))
    source.handle_datagram(encode_packet(MessageId.MODELDEF, model_def), "127.0.0.1", clock.now())
    frame = FrameOfData(1, rigid_bodies=(RigidBodyData(1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 2.0)),))
    packet = encode_packet(MessageId.FRAMEOFDATA, encode_frame_of_data(frame, NatNetVersion(4, 1)))
    source.handle_datagram(packet, "10.1.2.3", clock.now())  # not the server
    source.handle_datagram(packet[:2] + b"\xff\xff" + bytes(70_000), "127.0.0.1", clock.now())  # > 64 KiB
    source.handle_datagram(packet, "127.0.0.1", clock.now())  # not a unit quaternion
    counters = source.counters()
    assert counters["dropped_foreign_sender"] == 1
    assert counters["dropped_malformed"] == 1
    assert counters["dropped_invalid_pose"] == 1
    assert source.packets_dropped == 3 and source.latest(clock.now()) is None


def test_adapter_satisfies_the_seam(clock: SimulatedClock) -> None:
    source = create(NatNetConfig(rigid_body_name="thorax"), AdapterContext(now_s=clock.now))
    assert isinstance(source, BodyPoseSource)


def test_multicast_membership_request() -> None:
    assert multicast_membership("239.255.42.99", "0.0.0.0") == bytes([239, 255, 42, 99, 0, 0, 0, 0])


@pytest.mark.parametrize(
    "settings",
    [
        {},  # neither id nor name
        {"rigid_body_id": 1, "rigid_body_name": "thorax"},
        {"rigid_body_id": 1, "multicast_group": "192.168.1.5"},
        {"rigid_body_id": 1, "server_address": "motive.local"},
        {"rigid_body_id": 1, "motive_in_world": {"quat_xyzw": (0.0, 0.0, 0.0, 2.0)}},
        {"rigid_body_id": 1, "command_port": 0},
        {"rigid_body_id": 1, "rate_hz": 120},  # unknown key
    ],
)
def test_config_rejects(settings: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        NatNetConfig.model_validate(settings)


def test_config_defaults_are_motive_defaults() -> None:
    config = NatNetConfig(rigid_body_name="thorax")
    assert (config.command_port, config.data_port, config.multicast_group) == (1510, 1511, "239.255.42.99")
    assert config.motive_in_world.quat_xyzw == (0.0, 0.0, 0.0, 1.0)
