"""FRAMEOFDATA (message 7): one motion-capture frame, decoded and encoded, NatNet 3.0 to 4.1.

Payload layout (all little-endian), after the frame number (u32):

1. sections, each ``count i32`` (plus ``byte size i32`` of the records from 4.1 on): marker sets,
   legacy unlabeled markers, rigid bodies, skeletons, assets (4.1+), labeled markers, force plates,
   devices;
2. the suffix: timecode u32, timecode sub-frame u32, timestamp f64 [s], camera mid-exposure u64,
   data received u64, transmit u64 [host clock ticks], the precision timestamp (4.1+: seconds u32 +
   fraction u32), params u16 (bit 0 recording, bit 1 tracked models changed), then the 4-byte end
   tag the C SDK writes (accepted, not required).

A rigid-body record is 38 bytes: ``id i32; x, y, z f32 [m]; qx, qy, qz, qw f32; mean marker error
f32 [m]; params u16`` with params bit 0 = tracking valid. The decoder reads every record whole
before anything is returned, so no pose leaves this module without its tracking flag.

Positions here are in Motive's own frame (right-handed, Y up, metres): see ``frames`` for Z-up.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from adapters.natnet.wire import OLDEST_SUPPORTED, NatNetDecodeError, NatNetVersion, Reader, Writer

Vec3f = tuple[float, float, float]
Quat4f = tuple[float, float, float, float]

RIGID_BODY_RECORD = struct.Struct("<i3f4ffH")  # 38 bytes
MARKER_RECORD = struct.Struct("<i3ffHf")  # labeled and asset markers: id, position, size, params, residual
VEC3_RECORD = struct.Struct("<3f")
_FLOAT_RECORD = struct.Struct("<f")

TRACKING_VALID = 0x01  # rigid-body params bit 0
PARAM_RECORDING = 0x01  # frame params bit 0
PARAM_TRACKED_MODELS_CHANGED = 0x02  # frame params bit 1
_END_TAG_BYTES = 4
_PRECISION_FOR_4_0 = (10, 14)  # bytes left after the transmit stamp when a 4.0 sender includes it


@dataclass(frozen=True, slots=True)
class RigidBodyData:
    """One rigid body in a frame, in Motive's frame (Y up).

    Attributes:
        id: Motive's streaming id of the body.
        position_m: origin of the body in Motive's frame [m].
        quat_xyzw: orientation of the body in Motive's frame (x, y, z, w).
        mean_marker_error_m: mean marker residual [m].
        params: flag bits; bit 0 is "tracking valid" (clear while the body is occluded).
    """

    id: int
    position_m: Vec3f
    quat_xyzw: Quat4f
    mean_marker_error_m: float = 0.0
    params: int = TRACKING_VALID

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & TRACKING_VALID)


@dataclass(frozen=True, slots=True)
class MarkerSetData:
    name: str
    positions_m: tuple[Vec3f, ...] = ()


@dataclass(frozen=True, slots=True)
class SkeletonData:
    id: int
    bones: tuple[RigidBodyData, ...] = ()


@dataclass(frozen=True, slots=True)
class MarkerData:
    """A labeled (or asset) marker: position [m], size [m], params bits, residual [m]."""

    id: int
    position_m: Vec3f
    size_m: float = 0.0
    params: int = 0
    residual_m: float = 0.0


@dataclass(frozen=True, slots=True)
class AssetData:
    id: int
    rigid_bodies: tuple[RigidBodyData, ...] = ()
    markers: tuple[MarkerData, ...] = ()


@dataclass(frozen=True, slots=True)
class AnalogData:
    """A force plate or a device: per channel, the samples of this frame."""

    id: int
    channels: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True, slots=True)
class FrameOfData:
    """A decoded FRAMEOFDATA payload.

    Attributes:
        frame_number: Motive's frame counter.
        timestamp_s: Motive's own timestamp [s] (seconds since its clock started).
        camera_mid_exposure_ticks, camera_data_received_ticks, transmit_ticks: host clock ticks
            (see ``ServerInfo.high_res_clock_frequency_hz``).
        precision_timestamp_s, precision_timestamp_fraction: the 4.1 precision timestamp (whole
            seconds, and the fraction in units of 2**-32 s); None when the sender has none.
        params: frame flag bits (see :attr:`is_recording`, :attr:`tracked_models_changed`).
    """

    frame_number: int
    marker_sets: tuple[MarkerSetData, ...] = ()
    unlabeled_markers_m: tuple[Vec3f, ...] = ()
    rigid_bodies: tuple[RigidBodyData, ...] = ()
    skeletons: tuple[SkeletonData, ...] = ()
    assets: tuple[AssetData, ...] = ()
    labeled_markers: tuple[MarkerData, ...] = ()
    force_plates: tuple[AnalogData, ...] = ()
    devices: tuple[AnalogData, ...] = ()
    timecode: int = 0
    timecode_subframe: int = 0
    timestamp_s: float = 0.0
    camera_mid_exposure_ticks: int = 0
    camera_data_received_ticks: int = 0
    transmit_ticks: int = 0
    precision_timestamp_s: int | None = None
    precision_timestamp_fraction: int | None = None
    params: int = 0

    @property
    def is_recording(self) -> bool:
        return bool(self.params & PARAM_RECORDING)

    @property
    def tracked_models_changed(self) -> bool:
        return bool(self.params & PARAM_TRACKED_MODELS_CHANGED)

    def rigid_body(self, body_id: int) -> RigidBodyData | None:
        """The top-level rigid body with streaming id ``body_id``, or None if the frame has none."""
        return next((body for body in self.rigid_bodies if body.id == body_id), None)


def _check_version(version: NatNetVersion) -> None:
    if version < OLDEST_SUPPORTED:
        raise NatNetDecodeError(f"NatNet {version} is older than {OLDEST_SUPPORTED}, which this codec reads")


def _read_rigid_body(reader: Reader) -> RigidBodyData:
    body_id, x, y, z, qx, qy, qz, qw, error, params = reader.unpack(RIGID_BODY_RECORD, "rigid body")
    return RigidBodyData(body_id, (x, y, z), (qx, qy, qz, qw), error, params)


def _read_marker(reader: Reader) -> MarkerData:
    marker_id, x, y, z, size, params, residual = reader.unpack(MARKER_RECORD, "marker")
    return MarkerData(marker_id, (x, y, z), size, params, residual)


def _read_vec3(reader: Reader) -> Vec3f:
    x, y, z = reader.unpack(VEC3_RECORD, "marker position")
    return (x, y, z)


def _read_analog(reader: Reader) -> AnalogData:
    analog_id = reader.i32("analog id")
    channels = []
    for _ in range(reader.count(4, "analog channel")):
        samples = reader.count(4, "analog sample")
        channels.append(tuple(reader.f32("analog sample") for _ in range(samples)))
    return AnalogData(analog_id, tuple(channels))


def decode_frame_of_data(payload: bytes, version: NatNetVersion) -> FrameOfData:
    """Decode a FRAMEOFDATA payload (the bytes after the 4-byte packet header).

    Raises:
        NatNetDecodeError: the payload is not a valid frame for ``version`` (nothing else escapes).
    """
    _check_version(version)
    reader = Reader(payload)
    frame_number = reader.u32("frame number")

    count, end = reader.section(version, 5, "marker set")
    marker_sets = []
    for _ in range(count):
        name = reader.cstring("marker set name")
        positions = tuple(_read_vec3(reader) for _ in range(reader.count(12, "marker")))
        marker_sets.append(MarkerSetData(name, positions))
    reader.end_section(end, "marker sets")

    count, end = reader.section(version, 12, "unlabeled marker")
    unlabeled = tuple(_read_vec3(reader) for _ in range(count))
    reader.end_section(end, "unlabeled markers")

    count, end = reader.section(version, RIGID_BODY_RECORD.size, "rigid body")
    rigid_bodies = tuple(_read_rigid_body(reader) for _ in range(count))
    reader.end_section(end, "rigid bodies")

    count, end = reader.section(version, 8, "skeleton")
    skeletons = []
    for _ in range(count):
        skeleton_id = reader.i32("skeleton id")
        bones = tuple(_read_rigid_body(reader) for _ in range(reader.count(RIGID_BODY_RECORD.size, "bone")))
        skeletons.append(SkeletonData(skeleton_id, bones))
    reader.end_section(end, "skeletons")

    assets = []
    if version.has_section_sizes:
        count, end = reader.section(version, 12, "asset")
        for _ in range(count):
            asset_id = reader.i32("asset id")
            bodies = tuple(
                _read_rigid_body(reader) for _ in range(reader.count(RIGID_BODY_RECORD.size, "asset body"))
            )
            markers = tuple(
                _read_marker(reader) for _ in range(reader.count(MARKER_RECORD.size, "asset marker"))
            )
            assets.append(AssetData(asset_id, bodies, markers))
        reader.end_section(end, "assets")

    count, end = reader.section(version, MARKER_RECORD.size, "labeled marker")
    labeled = tuple(_read_marker(reader) for _ in range(count))
    reader.end_section(end, "labeled markers")

    count, end = reader.section(version, 8, "force plate")
    force_plates = tuple(_read_analog(reader) for _ in range(count))
    reader.end_section(end, "force plates")

    count, end = reader.section(version, 8, "device")
    devices = tuple(_read_analog(reader) for _ in range(count))
    reader.end_section(end, "devices")

    timecode = reader.u32("timecode")
    timecode_subframe = reader.u32("timecode sub-frame")
    timestamp_s = reader.f64("timestamp")
    mid_exposure = reader.u64("mid-exposure stamp")
    data_received = reader.u64("data-received stamp")
    transmit = reader.u64("transmit stamp")
    precision_s: int | None = None
    precision_fraction: int | None = None
    # 4.1 always sends the precision timestamp. Official 4.0 samples disagree on whether 4.0 does;
    # the bytes left tell (params + optional end tag is 2 or 6 bytes, with the stamp 10 or 14).
    if version.has_section_sizes or (version.major == 4 and reader.remaining in _PRECISION_FOR_4_0):
        precision_s = reader.u32("precision timestamp seconds")
        precision_fraction = reader.u32("precision timestamp fraction")
    params = reader.u16("frame params")
    if reader.remaining not in (0, _END_TAG_BYTES):
        raise NatNetDecodeError(f"{reader.remaining} unexpected bytes after the frame suffix")
    return FrameOfData(
        frame_number=frame_number,
        marker_sets=tuple(marker_sets),
        unlabeled_markers_m=unlabeled,
        rigid_bodies=rigid_bodies,
        skeletons=tuple(skeletons),
        assets=tuple(assets),
        labeled_markers=labeled,
        force_plates=force_plates,
        devices=devices,
        timecode=timecode,
        timecode_subframe=timecode_subframe,
        timestamp_s=timestamp_s,
        camera_mid_exposure_ticks=mid_exposure,
        camera_data_received_ticks=data_received,
        transmit_ticks=transmit,
        precision_timestamp_s=precision_s,
        precision_timestamp_fraction=precision_fraction,
        params=params,
    )


def _write_rigid_body(writer: Writer, body: RigidBodyData) -> None:
    writer.pack(
        RIGID_BODY_RECORD, body.id, *body.position_m, *body.quat_xyzw, body.mean_marker_error_m, body.params
    )


def _write_marker(writer: Writer, marker: MarkerData) -> None:
    writer.pack(MARKER_RECORD, marker.id, *marker.position_m, marker.size_m, marker.params, marker.residual_m)


def _write_analog(writer: Writer, analog: AnalogData) -> None:
    writer.i32(analog.id)
    writer.i32(len(analog.channels))
    for samples in analog.channels:
        writer.i32(len(samples))
        for sample in samples:
            writer.pack(_FLOAT_RECORD, sample)


def encode_frame_of_data(frame: FrameOfData, version: NatNetVersion) -> bytes:
    """Encode ``frame`` as a FRAMEOFDATA payload for ``version`` (what Motive would send).

    The precision timestamp is written for 4.1 (zeros when the frame has none) and for 4.0 when
    the frame has one; the 4-byte end tag is always written.

    Raises:
        ValueError: the frame holds something ``version`` cannot carry (assets before 4.1, a
            precision timestamp before 4.0).
    """
    if version < OLDEST_SUPPORTED:
        raise ValueError(f"cannot encode NatNet {version}: older than {OLDEST_SUPPORTED}")
    if frame.assets and not version.has_section_sizes:
        raise ValueError(f"NatNet {version} has no asset section")
    has_precision = frame.precision_timestamp_s is not None or frame.precision_timestamp_fraction is not None
    if has_precision and version.major < 4:
        raise ValueError(f"NatNet {version} has no precision timestamp")

    writer = Writer()
    writer.u32(frame.frame_number)

    body = Writer()
    for marker_set in frame.marker_sets:
        body.cstring(marker_set.name)
        body.i32(len(marker_set.positions_m))
        for position in marker_set.positions_m:
            body.pack(VEC3_RECORD, *position)
    writer.section(version, len(frame.marker_sets), body)

    body = Writer()
    for position in frame.unlabeled_markers_m:
        body.pack(VEC3_RECORD, *position)
    writer.section(version, len(frame.unlabeled_markers_m), body)

    body = Writer()
    for rigid_body in frame.rigid_bodies:
        _write_rigid_body(body, rigid_body)
    writer.section(version, len(frame.rigid_bodies), body)

    body = Writer()
    for skeleton in frame.skeletons:
        body.i32(skeleton.id)
        body.i32(len(skeleton.bones))
        for bone in skeleton.bones:
            _write_rigid_body(body, bone)
    writer.section(version, len(frame.skeletons), body)

    if version.has_section_sizes:
        body = Writer()
        for asset in frame.assets:
            body.i32(asset.id)
            body.i32(len(asset.rigid_bodies))
            for rigid_body in asset.rigid_bodies:
                _write_rigid_body(body, rigid_body)
            body.i32(len(asset.markers))
            for marker in asset.markers:
                _write_marker(body, marker)
        writer.section(version, len(frame.assets), body)

    body = Writer()
    for marker in frame.labeled_markers:
        _write_marker(body, marker)
    writer.section(version, len(frame.labeled_markers), body)

    for analogs in (frame.force_plates, frame.devices):
        body = Writer()
        for analog in analogs:
            _write_analog(body, analog)
        writer.section(version, len(analogs), body)

    writer.u32(frame.timecode)
    writer.u32(frame.timecode_subframe)
    writer.f64(frame.timestamp_s)
    writer.u64(frame.camera_mid_exposure_ticks)
    writer.u64(frame.camera_data_received_ticks)
    writer.u64(frame.transmit_ticks)
    if version.has_section_sizes or has_precision:
        writer.u32(frame.precision_timestamp_s or 0)
        writer.u32(frame.precision_timestamp_fraction or 0)
    writer.u16(frame.params)
    writer.u32(0)  # end-of-data tag
    return writer.getvalue()
