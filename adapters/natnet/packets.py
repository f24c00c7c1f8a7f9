"""The NatNet codec: packet header, SERVERINFO, requests, and one entry point to decode a datagram.

This is the project's own decoder and encoder, not the ``natnet`` PyPI package: that package has
no encoder (the fake Motive server needs one) and it does not read the 4.1 precision timestamp,
so on 4.1 it reads the frame params, and with them the "tracked models changed" bit this adapter
acts on, from the wrong bytes.

Packet: ``message id u16, payload size u16`` (little-endian), then the payload. Frames and model
definitions depend on the protocol version, which the server announces in SERVERINFO; the other
messages do not. Decoding raises :class:`NatNetDecodeError` and nothing else, whatever the bytes.

The frame and model-definition codecs live in ``frame_of_data`` and ``model_def``; everything is
re-exported here so that users import one module.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from adapters.natnet.frame_of_data import (
    AnalogData,
    AssetData,
    FrameOfData,
    MarkerData,
    MarkerSetData,
    RigidBodyData,
    SkeletonData,
    decode_frame_of_data,
    encode_frame_of_data,
)
from adapters.natnet.model_def import (
    MarkerSetDescription,
    ModelDef,
    RawDescription,
    RigidBodyDescription,
    RigidBodyMarker,
    SkeletonDescription,
    decode_model_def,
    encode_model_def,
)
from adapters.natnet.wire import NatNetDecodeError, NatNetVersion

__all__ = [
    "MAX_PACKET_BYTES",
    "SERVER_DEFAULT_VERSION",
    "AnalogData",
    "AssetData",
    "FrameOfData",
    "MarkerData",
    "MarkerSetData",
    "MarkerSetDescription",
    "MessageId",
    "ModelDef",
    "NatNetDecodeError",
    "NatNetVersion",
    "Packet",
    "RawDescription",
    "RawMessage",
    "RigidBodyData",
    "RigidBodyDescription",
    "RigidBodyMarker",
    "ServerInfo",
    "SkeletonData",
    "SkeletonDescription",
    "decode_connect",
    "decode_frame_of_data",
    "decode_model_def",
    "decode_packet",
    "decode_server_info",
    "encode_connect",
    "encode_frame_of_data",
    "encode_model_def",
    "encode_packet",
    "encode_request",
    "encode_server_info",
    "split_packet",
]

#: Larger datagrams are refused outright (NatNet's own limit is below this).
MAX_PACKET_BYTES = 64 * 1024

_HEADER = struct.Struct("<HH")
_NAME_BYTES = 256
_SENDER_BYTES = _NAME_BYTES + 4 + 4  # sSender: name, app version, NatNet version
_CONNECTION_INFO = struct.Struct("<QHB4s")  # clock frequency, data port, is multicast, group address
_CONNECT_PAYLOAD_BYTES = 271  # what the NatNet SDK sends: "Ping", padding, requested version
_CONNECT_VERSION_OFFSET = 265

#: Asked for in NAT_CONNECT: "whatever the server streams by default".
SERVER_DEFAULT_VERSION = NatNetVersion(0, 0)


class MessageId(IntEnum):
    NAT_CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    UNRECOGNIZED_REQUEST = 100


@dataclass(frozen=True, slots=True)
class ServerInfo:
    """SERVERINFO: who the server is and which protocol version its frames use.

    Attributes:
        app_name: the server application ("Motive").
        app_version: the application's version (major, minor, build, revision).
        natnet_version: the protocol version of the frames and model definitions it sends.
        high_res_clock_frequency_hz: tick rate of the frame's ``*_ticks`` stamps [Hz] (0: not sent).
        data_port: the server's data port (0: not sent).
        is_multicast: whether the server streams to a multicast group.
        multicast_group: that group's IPv4 address.
    """

    app_name: str
    app_version: tuple[int, int, int, int]
    natnet_version: NatNetVersion
    high_res_clock_frequency_hz: int = 0
    data_port: int = 0
    is_multicast: bool = False
    multicast_group: str = "0.0.0.0"


@dataclass(frozen=True, slots=True)
class RawMessage:
    """Any other message (requests, responses, message strings), payload uninterpreted."""

    message_id: MessageId
    payload: bytes = b""


Packet = ServerInfo | ModelDef | FrameOfData | RawMessage


def split_packet(data: bytes) -> tuple[MessageId, bytes]:
    """Check a datagram's header and return its message id and payload.

    Bytes after the announced payload are ignored (the SDK's requests carry a stray NUL).

    Raises:
        NatNetDecodeError: too large, shorter than its header says, or an unknown message id.
    """
    if len(data) > MAX_PACKET_BYTES:
        raise NatNetDecodeError(f"{len(data)}-byte datagram is over the {MAX_PACKET_BYTES}-byte limit")
    if len(data) < _HEADER.size:
        raise NatNetDecodeError(f"{len(data)}-byte datagram is shorter than the NatNet header")
    message_id, payload_size = _HEADER.unpack_from(data)
    try:
        kind = MessageId(message_id)
    except ValueError:
        raise NatNetDecodeError(f"unknown message id {message_id}") from None
    if _HEADER.size + payload_size > len(data):
        raise NatNetDecodeError(f"truncated: header announces {payload_size} bytes, {len(data) - 4} arrived")
    return kind, bytes(data[_HEADER.size : _HEADER.size + payload_size])


def encode_packet(message_id: MessageId, payload: bytes = b"") -> bytes:
    """Header + payload; raise ``ValueError`` if the payload does not fit the u16 size field."""
    if len(payload) > 0xFFFF:
        raise ValueError(f"{len(payload)}-byte payload does not fit in one NatNet packet")
    return _HEADER.pack(int(message_id), len(payload)) + payload


def decode_server_info(payload: bytes) -> ServerInfo:
    """Decode SERVERINFO; the connection info (3.0+) is optional, the sender block is not."""
    if len(payload) < _SENDER_BYTES:
        raise NatNetDecodeError(f"SERVERINFO of {len(payload)} bytes is shorter than {_SENDER_BYTES}")
    name = payload[:_NAME_BYTES].partition(b"\0")[0].decode("utf-8", errors="replace")
    app = payload[_NAME_BYTES : _NAME_BYTES + 4]
    natnet = NatNetVersion(*payload[_NAME_BYTES + 4 : _SENDER_BYTES])
    info = ServerInfo(name, (app[0], app[1], app[2], app[3]), natnet)
    if len(payload) >= _SENDER_BYTES + _CONNECTION_INFO.size:
        frequency, port, multicast, group = _CONNECTION_INFO.unpack_from(payload, _SENDER_BYTES)
        info = ServerInfo(
            info.app_name,
            info.app_version,
            natnet,
            frequency,
            port,
            bool(multicast),
            ".".join(map(str, group)),
        )
    return info


def encode_server_info(info: ServerInfo) -> bytes:
    """The SERVERINFO payload Motive sends (sender block + connection info)."""
    name = info.app_name.encode("utf-8")
    if len(name) >= _NAME_BYTES or b"\0" in name:
        raise ValueError(f"application name {info.app_name!r} does not fit in {_NAME_BYTES - 1} bytes")
    group = bytes(int(part) for part in info.multicast_group.split("."))
    if len(group) != 4:
        raise ValueError(f"{info.multicast_group!r} is not an IPv4 address")
    return (
        name.ljust(_NAME_BYTES, b"\0")
        + bytes(info.app_version)
        + bytes(info.natnet_version)
        + _CONNECTION_INFO.pack(
            info.high_res_clock_frequency_hz, info.data_port, int(info.is_multicast), group
        )
    )


def encode_connect(requested_version: NatNetVersion = SERVER_DEFAULT_VERSION) -> bytes:
    """A NAT_CONNECT packet as the NatNet SDK sends it; version 0.0 asks for the server's own."""
    payload = bytearray(_CONNECT_PAYLOAD_BYTES)
    payload[:4] = b"Ping"
    payload[_CONNECT_VERSION_OFFSET : _CONNECT_VERSION_OFFSET + 4] = bytes(requested_version)
    return encode_packet(MessageId.NAT_CONNECT, bytes(payload))


def decode_connect(payload: bytes) -> NatNetVersion:
    """The version a NAT_CONNECT asks for (0.0 when it names none, as older clients send "Ping")."""
    if len(payload) < _CONNECT_VERSION_OFFSET + 4:
        return SERVER_DEFAULT_VERSION
    return NatNetVersion(*payload[_CONNECT_VERSION_OFFSET : _CONNECT_VERSION_OFFSET + 4])


def encode_request(message_id: MessageId) -> bytes:
    """An empty request (REQUEST_MODELDEF, REQUEST_FRAMEOFDATA, KEEPALIVE, DISCONNECT).

    Like the SDK, a NUL follows the zero-size payload (servers read it as an empty string).
    """
    return encode_packet(message_id) + b"\0"


def decode_packet(data: bytes, version: NatNetVersion | None) -> Packet:
    """Decode one datagram; ``version`` is the server's protocol version (None before SERVERINFO).

    Raises:
        NatNetDecodeError: invalid packet, or a frame / model definition while ``version`` is None.
    """
    message_id, payload = split_packet(data)
    if message_id is MessageId.SERVERINFO:
        return decode_server_info(payload)
    if message_id in (MessageId.MODELDEF, MessageId.FRAMEOFDATA):
        if version is None:
            raise NatNetDecodeError(f"{message_id.name} before the server announced its NatNet version")
        if message_id is MessageId.MODELDEF:
            return decode_model_def(payload, version)
        return decode_frame_of_data(payload, version)
    return RawMessage(message_id, payload)
