"""The NatNet codec (adapters.natnet.packets) and the Y-up to Z-up conversion (adapters.natnet.frames)."""

from __future__ import annotations

import contextlib
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adapters.natnet.frame_of_data import RIGID_BODY_RECORD
from adapters.natnet.frames import (
    ROTATION_YUP_TO_ZUP,
    Registration,
    motive_pose_in_world,
    position_yup_to_zup,
    quat_yup_to_zup,
)
from adapters.natnet.packets import (
    MAX_PACKET_BYTES,
    AnalogData,
    AssetData,
    FrameOfData,
    MarkerData,
    MarkerSetData,
    MarkerSetDescription,
    MessageId,
    ModelDef,
    NatNetDecodeError,
    NatNetVersion,
    RawDescription,
    RigidBodyData,
    RigidBodyDescription,
    RigidBodyMarker,
    ServerInfo,
    SkeletonData,
    SkeletonDescription,
    decode_connect,
    decode_frame_of_data,
    decode_model_def,
    decode_packet,
    decode_server_info,
    encode_connect,
    encode_frame_of_data,
    encode_model_def,
    encode_packet,
    encode_server_info,
    split_packet,
)
from adapters.natnet.wire import Writer
from common.rotations import axis_angle_to_matrix, quat_normalized, quat_to_matrix

V3_1 = NatNetVersion(3, 1)
V4_0 = NatNetVersion(4, 0)
V4_1 = NatNetVersion(4, 1)
VERSIONS = (V3_1, V4_0, V4_1)

# -- hand-built packets, independent of the encoder -------------------------------------------


def _rigid_body_bytes(
    body_id: int, position: tuple[float, ...], quat: tuple[float, ...], params: int
) -> bytes:
    return struct.pack("<i3f4ffH", body_id, *position, *quat, 0.0005, params)


def _hand_built_frame(version: NatNetVersion, params: int) -> bytes:
    """A frame with two rigid bodies and nothing else, laid out as the NatNet documentation says."""
    bodies = _rigid_body_bytes(3, (0.5, 1.25, -2.0), (0.0, 0.5, 0.0, 0.75), 0x01) + _rigid_body_bytes(
        4, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), 0x00
    )
    sized = version.has_section_sizes

    def empty() -> bytes:
        return struct.pack("<ii", 0, 0) if sized else struct.pack("<i", 0)

    payload = struct.pack("<I", 77) + empty() + empty()  # frame number, marker sets, unlabeled markers
    payload += struct.pack("<ii", 2, len(bodies)) + bodies if sized else struct.pack("<i", 2) + bodies
    payload += empty()  # skeletons
    if sized:
        payload += empty()  # assets
    payload += empty() + empty() + empty()  # labeled markers, force plates, devices
    payload += struct.pack("<IIdQQQ", 5, 6, 12.5, 100, 200, 300)
    if sized:
        payload += struct.pack("<II", 1234, 2**31)  # precision timestamp: 1234.5 s
    payload += struct.pack("<Hi", params, 0)  # params, end tag
    return struct.pack("<HH", 7, len(payload)) + payload


@pytest.mark.parametrize("version", VERSIONS, ids=str)
def test_hand_built_frame_decodes_field_by_field(version: NatNetVersion) -> None:
    frame = decode_packet(_hand_built_frame(version, params=0x02), version)
    assert isinstance(frame, FrameOfData)
    assert frame.frame_number == 77
    assert [body.id for body in frame.rigid_bodies] == [3, 4]
    tracked, occluded = frame.rigid_bodies
    assert tracked.position_m == (0.5, 1.25, -2.0)
    assert tracked.quat_xyzw == (0.0, 0.5, 0.0, 0.75)
    assert tracked.mean_marker_error_m == pytest.approx(0.0005)
    assert tracked.tracking_valid and not occluded.tracking_valid
    assert (frame.timecode, frame.timecode_subframe, frame.timestamp_s) == (5, 6, 12.5)
    assert (frame.camera_mid_exposure_ticks, frame.camera_data_received_ticks, frame.transmit_ticks) == (
        100,
        200,
        300,
    )
    # The params after the 4.1 precision timestamp are read from the right bytes.
    assert frame.tracked_models_changed and not frame.is_recording
    if version.has_section_sizes:
        assert (frame.precision_timestamp_s, frame.precision_timestamp_fraction) == (1234, 2**31)
    else:
        assert frame.precision_timestamp_s is None


def test_rigid_body_record_is_38_bytes() -> None:
    assert RIGID_BODY_RECORD.size == 38


def test_4_1_section_size_that_disagrees_with_the_records_is_refused() -> None:
    packet = bytearray(_hand_built_frame(V4_1, params=0))
    rigid_size_offset = 4 + 4 + 8 + 8 + 4  # header, frame number, two empty sections, rigid count
    packet[rigid_size_offset : rigid_size_offset + 4] = struct.pack("<i", 38)  # two records are 76
    with pytest.raises(NatNetDecodeError, match="byte size"):
        decode_packet(bytes(packet), V4_1)


def test_4_0_frame_with_or_without_precision_timestamp() -> None:
    base = FrameOfData(frame_number=9, params=0x02)
    with_stamp = FrameOfData(
        frame_number=9, params=0x02, precision_timestamp_s=7, precision_timestamp_fraction=8
    )
    for frame in (base, with_stamp):
        decoded = decode_frame_of_data(encode_frame_of_data(frame, V4_0), V4_0)
        assert decoded == frame
        assert decoded.tracked_models_changed


def test_header_checks() -> None:
    frame = encode_packet(MessageId.FRAMEOFDATA, encode_frame_of_data(FrameOfData(1), V4_1))
    with pytest.raises(NatNetDecodeError, match="truncated"):
        split_packet(frame[:-10])
    with pytest.raises(NatNetDecodeError, match="shorter than the NatNet header"):
        split_packet(b"\x07\x00")
    with pytest.raises(NatNetDecodeError, match="unknown message id"):
        split_packet(struct.pack("<HH", 55, 0))
    with pytest.raises(NatNetDecodeError, match="limit"):
        split_packet(struct.pack("<HH", 7, 0) + bytes(MAX_PACKET_BYTES))
    with pytest.raises(NatNetDecodeError, match="before the server announced"):
        decode_packet(frame, None)
    with pytest.raises(NatNetDecodeError, match="older than"):
        decode_packet(frame, NatNetVersion(2, 10))


def test_connect_carries_the_requested_version() -> None:
    message_id, payload = split_packet(encode_connect(NatNetVersion(4, 1)))
    assert message_id is MessageId.NAT_CONNECT
    assert payload.startswith(b"Ping")
    assert decode_connect(payload) == NatNetVersion(4, 1)
    assert decode_connect(b"Ping\0") == NatNetVersion(0, 0)


def test_short_server_info_without_connection_block() -> None:
    payload = b"Motive".ljust(256, b"\0") + bytes((2, 3, 0, 0)) + bytes((3, 1, 0, 0))
    info = decode_server_info(payload)
    assert info == ServerInfo("Motive", (2, 3, 0, 0), NatNetVersion(3, 1, 0, 0))
    with pytest.raises(NatNetDecodeError):
        decode_server_info(payload[:-1])


# -- round trips ------------------------------------------------------------------------------

f32 = st.floats(width=32, allow_nan=False)
vec3 = st.tuples(f32, f32, f32)
i32 = st.integers(-(2**31), 2**31 - 1)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
names = st.text(st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)), max_size=12)


def tuples_of(element: st.SearchStrategy[object], max_size: int = 3) -> st.SearchStrategy[tuple[object, ...]]:
    return st.lists(element, max_size=max_size).map(tuple)


rigid_bodies = st.builds(RigidBodyData, i32, vec3, st.tuples(f32, f32, f32, f32), f32, u16)
markers = st.builds(MarkerData, i32, vec3, f32, u16, f32)
analogs = st.builds(AnalogData, i32, tuples_of(tuples_of(f32)))


@st.composite
def frames(draw: st.DrawFn, version: NatNetVersion) -> FrameOfData:
    if version.has_section_sizes or (version.major == 4 and draw(st.booleans())):
        precision: tuple[int | None, int | None] = (draw(u32), draw(u32))
    else:
        precision = (None, None)
    return FrameOfData(
        frame_number=draw(u32),
        marker_sets=draw(tuples_of(st.builds(MarkerSetData, names, tuples_of(vec3)))),
        unlabeled_markers_m=draw(tuples_of(vec3)),
        rigid_bodies=draw(tuples_of(rigid_bodies, 5)),
        skeletons=draw(tuples_of(st.builds(SkeletonData, i32, tuples_of(rigid_bodies)))),
        assets=draw(tuples_of(st.builds(AssetData, i32, tuples_of(rigid_bodies), tuples_of(markers))))
        if version.has_section_sizes
        else (),
        labeled_markers=draw(tuples_of(markers)),
        force_plates=draw(tuples_of(analogs)),
        devices=draw(tuples_of(analogs)),
        timecode=draw(u32),
        timecode_subframe=draw(u32),
        timestamp_s=draw(st.floats(allow_nan=False)),
        camera_mid_exposure_ticks=draw(u64),
        camera_data_received_ticks=draw(u64),
        transmit_ticks=draw(u64),
        precision_timestamp_s=precision[0],
        precision_timestamp_fraction=precision[1],
        params=draw(u16),
    )


def _camera_description(name: str) -> RawDescription:
    writer = Writer()
    writer.cstring(name)
    writer.raw(struct.pack("<3f4f", 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0))
    return RawDescription(5, writer.getvalue())


@st.composite
def model_defs(draw: st.DrawFn, version: NatNetVersion) -> ModelDef:
    marker_names = names if version.major >= 4 else st.just("")
    body_markers = tuples_of(st.builds(RigidBodyMarker, vec3, i32, marker_names))
    bodies = st.builds(RigidBodyDescription, names, i32, i32, vec3, body_markers)
    options: list[st.SearchStrategy[object]] = [
        bodies,
        st.builds(MarkerSetDescription, names, tuples_of(names)),
        st.builds(SkeletonDescription, names, i32, tuples_of(bodies)),
        names.map(_camera_description),
    ]
    if version.has_section_sizes:  # 4.1 can skip any dataset by its byte size, even unknown types
        options.append(st.builds(RawDescription, st.integers(3, 40), st.binary(max_size=20)))
    return ModelDef(draw(tuples_of(st.one_of(options), 5)))  # type: ignore[arg-type]


@pytest.mark.slow
@pytest.mark.parametrize("version", VERSIONS, ids=str)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_frame_round_trip(version: NatNetVersion, data: st.DataObject) -> None:
    frame = data.draw(frames(version))
    packet = encode_packet(MessageId.FRAMEOFDATA, encode_frame_of_data(frame, version))
    assert decode_packet(packet, version) == frame


@pytest.mark.slow
@pytest.mark.parametrize("version", VERSIONS, ids=str)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_model_def_round_trip(version: NatNetVersion, data: st.DataObject) -> None:
    model_def = data.draw(model_defs(version))
    packet = encode_packet(MessageId.MODELDEF, encode_model_def(model_def, version))
    decoded = decode_packet(packet, version)
    assert decoded == model_def


@pytest.mark.slow
@settings(deadline=None)
@given(
    st.builds(
        ServerInfo,
        st.text(st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)), max_size=60),
        st.tuples(*[st.integers(0, 255)] * 4),
        st.builds(NatNetVersion, *[st.integers(0, 255)] * 4),
        u64,
        u16,
        st.booleans(),
        st.tuples(*[st.integers(0, 255)] * 4).map(lambda parts: ".".join(map(str, parts))),
    )
)
def test_server_info_round_trip(info: ServerInfo) -> None:
    assert decode_packet(encode_packet(MessageId.SERVERINFO, encode_server_info(info)), None) == info


def test_model_def_names_to_ids() -> None:
    model_def = ModelDef(
        (
            RigidBodyDescription("thorax", 3),
            SkeletonDescription("skeleton", 9, (RigidBodyDescription("hip", 1, parent_id=-1),)),
            RigidBodyDescription("wand", 5),
        )
    )
    assert model_def.rigid_body_ids_by_name() == {"thorax": 3, "wand": 5}


# -- hostile bytes ----------------------------------------------------------------------------


def _decode_everything(data: bytes, version: NatNetVersion) -> None:
    for decode in (
        lambda: decode_packet(data, version),
        lambda: decode_frame_of_data(data, version),
        lambda: decode_model_def(data, version),
        lambda: decode_server_info(data),
    ):
        with contextlib.suppress(NatNetDecodeError):
            decode()


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400), st.sampled_from(VERSIONS))
def test_arbitrary_bytes_raise_only_the_codec_error(data: bytes, version: NatNetVersion) -> None:
    _decode_everything(data, version)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(st.data(), st.sampled_from(VERSIONS))
def test_damaged_frames_raise_only_the_codec_error(data: st.DataObject, version: NatNetVersion) -> None:
    payload = bytearray(encode_frame_of_data(data.draw(frames(version)), version))
    for _ in range(data.draw(st.integers(1, 4))):
        if payload:
            payload[data.draw(st.integers(0, len(payload) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(payload)))
    _decode_everything(bytes(payload[:cut]), version)
    _decode_everything(encode_packet(MessageId.FRAMEOFDATA, bytes(payload)), version)


# -- Y up to Z up -----------------------------------------------------------------------------


def _quat_about(axis: tuple[float, float, float], angle_rad: float) -> np.ndarray:
    half = angle_rad / 2.0
    return np.array([*(math.sin(half) * np.asarray(axis)), math.cos(half)])


def test_position_y_up_to_z_up() -> None:
    np.testing.assert_array_equal(position_yup_to_zup((1.0, 2.0, 3.0)), [1.0, -3.0, 2.0])
    # Motive's up (Y) is the world's up (Z).
    np.testing.assert_array_equal(ROTATION_YUP_TO_ZUP @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(ROTATION_YUP_TO_ZUP, axis_angle_to_matrix([math.pi / 2, 0.0, 0.0]), atol=1e-15)


@pytest.mark.parametrize(
    ("axis_yup", "axis_zup"),
    [
        ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
        ((1.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
        ((0.0, 0.0, 1.0), (0.0, -1.0, 0.0)),
    ],
    ids=["turn about up", "about x", "about motive z"],
)
def test_known_rotations(axis_yup: tuple[float, float, float], axis_zup: tuple[float, float, float]) -> None:
    angle = math.pi / 2
    np.testing.assert_allclose(quat_yup_to_zup(_quat_about(axis_yup, angle)), _quat_about(axis_zup, angle))


@pytest.mark.slow
@settings(deadline=None)
@given(st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: sum(c * c for c in q) > 0.01))
def test_quaternion_conversion_is_the_conjugated_rotation(quat: tuple[float, float, float, float]) -> None:
    q_yup = quat_normalized(quat)
    expected = ROTATION_YUP_TO_ZUP @ quat_to_matrix(q_yup) @ ROTATION_YUP_TO_ZUP.T
    np.testing.assert_allclose(quat_to_matrix(quat_yup_to_zup(q_yup)), expected, atol=1e-12)


def test_identity_registration_is_exact() -> None:
    position = np.float32([0.1, 0.2, 0.3]).astype(np.float64)
    quat = np.float32([0.1, 0.2, 0.3, math.sqrt(1 - 0.14)]).astype(np.float64)
    world_position, world_quat = motive_pose_in_world(position, quat, Registration())
    np.testing.assert_array_equal(world_position, position_yup_to_zup(position))
    np.testing.assert_array_equal(world_quat, quat_yup_to_zup(quat))


def test_registration_places_the_motive_frame_in_the_world() -> None:
    # Motive's frame turned 90 deg about the world's up axis and shifted by (1, 2, 0.5) m.
    registration = Registration((1.0, 2.0, 0.5), _quat_about((0.0, 0.0, 1.0), math.pi / 2))
    position, quat = motive_pose_in_world((1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), registration)
    np.testing.assert_allclose(position, [1.0, 3.0, 0.5], atol=1e-12)  # Motive's +x is the world's +y
    np.testing.assert_allclose(
        quat_to_matrix(quat), axis_angle_to_matrix([0.0, 0.0, math.pi / 2]), atol=1e-12
    )


@pytest.mark.parametrize("quat", [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.1), (math.nan, 0.0, 0.0, 1.0)])
def test_not_a_rotation_is_refused(quat: tuple[float, float, float, float]) -> None:
    with pytest.raises(ValueError):
        motive_pose_in_world((0.0, 0.0, 0.0), quat, Registration())
