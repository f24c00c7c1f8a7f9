"""MODELDEF (message 5): the data descriptions, where rigid-body names meet streaming ids.

Payload: ``dataset count i32``, then per dataset ``type i32`` (plus ``byte size i32`` from 4.1 on)
and the description. Types: 0 marker set, 1 rigid body, 2 skeleton, 3 force plate, 4 device,
5 camera, 6 asset. Marker sets, rigid bodies and skeletons are decoded; the others are parsed only
to find where they end (before 4.1 nothing else says so) and are kept as raw bytes, so that a
decoded model definition re-encodes to the same payload.

Rigid-body description (3.0+): ``name cstring; id i32; parent id i32; offset x, y, z f32 [m];
marker count i32; marker offsets (3 f32 each); marker active labels (i32 each)``; from 4.0 on
the marker names (cstring each) follow.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from adapters.natnet.frame_of_data import VEC3_RECORD, Vec3f
from adapters.natnet.wire import OLDEST_SUPPORTED, NatNetDecodeError, NatNetVersion, Reader, Writer

MARKER_SET, RIGID_BODY, SKELETON, FORCE_PLATE, DEVICE, CAMERA, ASSET = range(7)

_FORCE_PLATE_FLOATS = 2 + 3 + 12 * 12 + 4 * 3  # width, length, origin, calibration matrix, corners
_ASSET_MARKER = struct.Struct("<i3ffh")  # after the name: id, initial position, size, params


@dataclass(frozen=True, slots=True)
class RigidBodyMarker:
    offset_m: Vec3f
    active_label: int = 0
    name: str = ""


@dataclass(frozen=True, slots=True)
class RigidBodyDescription:
    """A rigid body as Motive defines it.

    Attributes:
        name: the asset name shown in Motive.
        id: the streaming id that frames carry.
        parent_id: the parent body's id (-1 for none; skeleton bones have parents).
        offset_m: offset from the parent [m].
        markers: marker offsets in the body frame [m], active labels and (4.0+) names.
    """

    name: str
    id: int
    parent_id: int = -1
    offset_m: Vec3f = (0.0, 0.0, 0.0)
    markers: tuple[RigidBodyMarker, ...] = ()


@dataclass(frozen=True, slots=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class SkeletonDescription:
    name: str
    id: int
    bones: tuple[RigidBodyDescription, ...] = ()


@dataclass(frozen=True, slots=True)
class RawDescription:
    """A dataset this codec does not interpret (force plate, device, camera, asset, or newer)."""

    type: int
    data: bytes


Description = MarkerSetDescription | RigidBodyDescription | SkeletonDescription | RawDescription


@dataclass(frozen=True, slots=True)
class ModelDef:
    """A decoded MODELDEF payload, datasets in the sender's order."""

    datasets: tuple[Description, ...] = ()

    @property
    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        """The top-level rigid bodies (not skeleton bones, whose ids live in another space)."""
        return tuple(d for d in self.datasets if isinstance(d, RigidBodyDescription))

    def rigid_body_ids_by_name(self) -> dict[str, int]:
        """Name -> streaming id of every top-level rigid body (the first wins on a duplicate name)."""
        ids: dict[str, int] = {}
        for body in self.rigid_bodies:
            ids.setdefault(body.name, body.id)
        return ids


def _read_rigid_body(reader: Reader, version: NatNetVersion) -> RigidBodyDescription:
    name = reader.cstring("rigid body name")
    body_id = reader.i32("rigid body id")
    parent_id = reader.i32("parent id")
    offset = reader.unpack(VEC3_RECORD, "rigid body offset")
    count = reader.count(16, "rigid body marker")
    offsets = [reader.unpack(VEC3_RECORD, "marker offset") for _ in range(count)]
    labels = [reader.i32("marker active label") for _ in range(count)]
    names = [reader.cstring("marker name") for _ in range(count)] if version.major >= 4 else [""] * count
    markers = tuple(
        RigidBodyMarker((o[0], o[1], o[2]), label, n)
        for o, label, n in zip(offsets, labels, names, strict=True)
    )
    return RigidBodyDescription(name, body_id, parent_id, (offset[0], offset[1], offset[2]), markers)


def _skip_uninterpreted(reader: Reader, kind: int, version: NatNetVersion) -> None:
    """Move ``reader`` past a description this codec keeps as raw bytes (pre-4.1 has no byte size)."""
    if kind == FORCE_PLATE:
        reader.i32("force plate id")
        reader.cstring("force plate serial")
        reader.take(4 * _FORCE_PLATE_FLOATS, "force plate geometry")
        reader.take(8, "force plate types")
        for _ in range(reader.count(1, "force plate channel")):
            reader.cstring("channel name")
    elif kind == DEVICE:
        reader.i32("device id")
        reader.cstring("device name")
        reader.cstring("device serial")
        reader.take(8, "device types")
        for _ in range(reader.count(1, "device channel")):
            reader.cstring("channel name")
    elif kind == CAMERA:
        reader.cstring("camera name")
        reader.take(12 + 16, "camera pose")
    elif kind == ASSET:
        reader.cstring("asset name")
        reader.take(8, "asset type and id")
        for _ in range(reader.count(1, "asset rigid body")):
            _read_rigid_body(reader, version)
        for _ in range(reader.count(1, "asset marker")):
            reader.cstring("asset marker name")
            reader.unpack(_ASSET_MARKER, "asset marker")
    else:
        raise NatNetDecodeError(f"unknown dataset type {kind} in a NatNet {version} model definition")


def decode_model_def(payload: bytes, version: NatNetVersion) -> ModelDef:
    """Decode a MODELDEF payload (the bytes after the 4-byte packet header).

    Raises:
        NatNetDecodeError: the payload is not a valid model definition for ``version``.
    """
    if version < OLDEST_SUPPORTED:
        raise NatNetDecodeError(f"NatNet {version} is older than {OLDEST_SUPPORTED}, which this codec reads")
    reader = Reader(payload)
    datasets: list[Description] = []
    for _ in range(reader.count(4, "dataset")):
        kind = reader.i32("dataset type")
        end: int | None = None
        if version.has_section_sizes:
            size = reader.i32("dataset byte size")
            if size < 0 or size > reader.remaining:
                raise NatNetDecodeError(f"dataset byte size {size} does not fit in {reader.remaining} bytes")
            end = reader.offset + size
        start = reader.offset
        description: Description
        if kind == MARKER_SET:
            name = reader.cstring("marker set name")
            names = tuple(reader.cstring("marker name") for _ in range(reader.count(1, "marker name")))
            description = MarkerSetDescription(name, names)
        elif kind == RIGID_BODY:
            description = _read_rigid_body(reader, version)
        elif kind == SKELETON:
            name = reader.cstring("skeleton name")
            skeleton_id = reader.i32("skeleton id")
            bones = tuple(_read_rigid_body(reader, version) for _ in range(reader.count(1, "bone")))
            description = SkeletonDescription(name, skeleton_id, bones)
        else:
            if end is not None:  # 4.1: the byte size skips anything, even types newer than this codec
                reader.offset = end
            else:
                _skip_uninterpreted(reader, kind, version)
            description = RawDescription(kind, payload[start : reader.offset])
        reader.end_section(end, f"dataset of type {kind}")
        datasets.append(description)
    return ModelDef(tuple(datasets))


def _write_rigid_body(writer: Writer, body: RigidBodyDescription, version: NatNetVersion) -> None:
    writer.cstring(body.name)
    writer.i32(body.id)
    writer.i32(body.parent_id)
    writer.pack(VEC3_RECORD, *body.offset_m)
    writer.i32(len(body.markers))
    for marker in body.markers:
        writer.pack(VEC3_RECORD, *marker.offset_m)
    for marker in body.markers:
        writer.i32(marker.active_label)
    if version.major >= 4:
        for marker in body.markers:
            writer.cstring(marker.name)


def encode_model_def(model_def: ModelDef, version: NatNetVersion) -> bytes:
    """Encode ``model_def`` as a MODELDEF payload for ``version`` (marker names only from 4.0 on)."""
    if version < OLDEST_SUPPORTED:
        raise ValueError(f"cannot encode NatNet {version}: older than {OLDEST_SUPPORTED}")
    writer = Writer()
    writer.i32(len(model_def.datasets))
    for description in model_def.datasets:
        body = Writer()
        if isinstance(description, MarkerSetDescription):
            kind = MARKER_SET
            body.cstring(description.name)
            body.i32(len(description.marker_names))
            for name in description.marker_names:
                body.cstring(name)
        elif isinstance(description, RigidBodyDescription):
            kind = RIGID_BODY
            _write_rigid_body(body, description, version)
        elif isinstance(description, SkeletonDescription):
            kind = SKELETON
            body.cstring(description.name)
            body.i32(description.id)
            body.i32(len(description.bones))
            for bone in description.bones:
                _write_rigid_body(body, bone, version)
        else:
            if description.type in (MARKER_SET, RIGID_BODY, SKELETON):
                raise ValueError(f"dataset type {description.type} is interpreted: use its description class")
            kind = description.type
            body.raw(description.data)
        data = body.getvalue()
        writer.i32(kind)
        if version.has_section_sizes:
            writer.i32(len(data))
        writer.raw(data)
    return writer.getvalue()
