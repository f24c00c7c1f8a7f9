"""Fuzzing of every decoder the control loop depends on, and of the adapters' receive callbacks.

Safety catalogue, failure mode 9: a malformed, truncated or oversized message is dropped and counted,
never an exception inside the loop or a device thread, never a default that means "valid". Each
decoder is fed hypothesis ``binary()`` and structured mutations of a valid message (truncation, bit
flips, overwritten, inserted, deleted and duplicated bytes, payloads beyond 64 KiB; for JSON also
wrong types, NaN / Infinity literals, huge numbers, deep nesting, unknown and missing keys, other
encodings and non-UTF-8 bytes):

- decoders raise nothing but their declared error class (NatNet ``NatNetDecodeError``; headset
  ``HeadsetCodecError``; bridged samples ``SampleCodecError``; commands ``CommandCodecError``; state
  ``StateCodecError``; recorded events pydantic's ``ValidationError``), and what they accept is
  within their limits;
- receive callbacks never raise at all, drop and count what they reject (the Zenoh inputs name each
  drop with a word of ``protocol.codec.DropReason``), and hand out only finite,
  unit-quaternion samples stamped with the daemon's receive time: the NatNet client's datagram
  handler, the HoloLens and bridge subscribers' Zenoh callbacks (``adapters.zenoh_input``, declared
  on a fake session), the command server's queryable callback (fake queries), and the SpaceMouse
  reader on arbitrary HID reports (``tests/kit/spacemouse_fakes.py`` under the real pyspacemouse parser);
- the MCAP reader never raises on arbitrary or damaged files and says where reading stopped.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import json
import math
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from kit.realtime import wait_until
from pydantic import ValidationError

from adapters.bridge.config import ZenohBodyInputConfig, ZenohJoystickInputConfig
from adapters.bridge.subscriber import BridgedBodySource, BridgedJoystickSource
from adapters.hololens.config import HoloLensConfig
from adapters.hololens.subscriber import HoloLensBodySource
from adapters.natnet.client import NatNetBodySource
from adapters.natnet.config import NatNetConfig
from adapters.natnet.frames import UNIT_QUAT_TOLERANCE
from adapters.natnet.packets import (
    FrameOfData,
    MessageId,
    ModelDef,
    NatNetDecodeError,
    NatNetVersion,
    RigidBodyData,
    RigidBodyDescription,
    ServerInfo,
    decode_connect,
    decode_frame_of_data,
    decode_model_def,
    decode_packet,
    decode_server_info,
    encode_frame_of_data,
    encode_model_def,
    encode_packet,
    encode_server_info,
    split_packet,
)
from adapters.registry import AdapterContext
from common.reasons import DropReason
from daemon.clock import SimulatedClock
from daemon.commands.queue import CommandQueue, CommandReply
from daemon.commands.zenoh_server import CommandServer
from daemon.config.models import Config
from daemon.record import Recorder, read_recording
from daemon.record.reader import MAGIC
from daemon.record.writer import EventMessage, decode_event, encode_event
from daemon.runtime import Daemon
from protocol.codec import MAX_PAYLOAD_BYTES, POSITION_LIMIT_M, QUAT_NORM_TOLERANCE
from protocol.commands import (
    CommandCodecError,
    decode_command_reply,
    decode_command_request,
)
from protocol.headset import HeadsetCodecError, decode_headset_pose
from protocol.keys import COMMANDS, Keys
from protocol.samples import (
    DEFLECTION_LIMIT,
    SampleCodecError,
    decode_body_sample,
    decode_joystick_sample,
)
from protocol.state import StateCodecError, StateMessage, decode_state, encode_state

pytestmark = pytest.mark.slow  # many hypothesis examples against every decoder

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SOME = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# -- valid messages to mutate ---------------------------------------------------------------------

HEADSET_POSE = {
    "schema_version": 1, "t_device_s": 1234.5678, "frame": "unity_left_handed",
    "position": [0.1, 1.6, 0.3], "quat_xyzw": [0.0, 0.0, 0.0, 1.0], "tracking": "tracked",
    "world_anchor_id": "anchor-1", "relocalization_count": 0, "frame_number": 17,
}  # fmt: skip
BODY_SAMPLE = {
    "schema_version": 1, "t_sender_s": 5120.0134, "frame_number": 88412,
    "position_in_world": [0.9, -0.1, 1.3], "quat_xyzw": [0.0, 0.0, 0.5, 0.8660254], "health": None,
}  # fmt: skip
JOYSTICK_SAMPLE = {
    "schema_version": 1, "t_sender_s": 12.5, "deflection": [0.1, -0.2, 0.3], "buttons": [True, False],
    "health": None,
}  # fmt: skip
COMMAND_REQUEST = {"schema_version": 1, "argument": "body"}
COMMAND_REPLY = {"schema_version": 1, "command": "mode", "accepted": True, "status": "armed", "reason": None}
EVENT = {"t": 1.5, "kind": "command", "detail": "arm from zenoh: accepted"}


@functools.cache
def state_document() -> dict[str, Any]:
    """A state message as the loopback daemon publishes it (its first ticks, armed by nobody)."""
    config = Config.model_validate({"zenoh": {"enabled": False}})
    with Daemon(config, SimulatedClock()) as daemon:
        state = daemon.pipeline.step(0.0)
    document: dict[str, Any] = json.loads(encode_state(state))
    return document


# Raw JSON fragments a sender may put where a value belongs.
NASTY_JSON = (
    "NaN", "-NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1e-400", "1" + "0" * 400, "-0",
    "null", "true", "false", '"1.0"', '""', "[]", "{}", "[1.0, 2.0]", '"\\ud800"', '"\\u0000"',
    "[" * 300 + "]" * 300, '{"a":' * 300 + "1" + "}" * 300, "0x10", "01", "1.", ".5", "+1",
    '"' + "x" * (MAX_PAYLOAD_BYTES + 10) + '"', "[" + "0," * 40000 + "0]",
)  # fmt: skip
SENTINEL = "__fuzz_sentinel__"
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield prefix
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _paths(item, (*prefix, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _paths(item, (*prefix, index))


@st.composite
def json_mutation(draw: st.DrawFn, document: dict[str, Any]) -> bytes:
    """``document`` with one value replaced (raw fragment or any JSON value), removed, or an extra
    key, then encoded (UTF-8, UTF-8 with BOM, UTF-16, or with stray non-UTF-8 bytes)."""
    root: Any = copy.deepcopy(document)
    path = draw(st.sampled_from(list(_paths(root))))
    kind = draw(st.sampled_from(("raw", "value", "delete", "extra_key")))
    raw: str | None = None
    if kind == "raw":
        raw = draw(st.sampled_from(NASTY_JSON))
        new: Any = SENTINEL
    elif kind == "value":
        new = draw(json_values)
    if not path:
        root = new if kind in ("raw", "value") else [root]
    else:
        parent = root
        for step in path[:-1]:
            parent = parent[step]
        if kind == "delete":
            del parent[path[-1]]
        elif kind == "extra_key":
            parent[path[-1]] = (
                {"unexpected": 1}
                if not isinstance(parent[path[-1]], dict)
                else {**parent[path[-1]], "unexpected": 1}
            )
        else:
            parent[path[-1]] = new
    text = json.dumps(root)  # NaN / Infinity floats become the (non-standard) literals
    if raw is not None:
        text = text.replace(f'"{SENTINEL}"', raw)
    encoding = draw(st.sampled_from(("utf-8", "utf-8", "utf-8-sig", "utf-16", "garbage")))
    if encoding == "garbage":
        return text.encode() + draw(st.sampled_from((b"\xff", b"\xc3", b"\xed\xa0\x80", b"\x00")))
    return text.encode(encoding)


@st.composite
def byte_mutation(draw: st.DrawFn, valid: bytes) -> bytes:
    """``valid`` damaged 1 to 4 times: truncated, bits flipped, bytes overwritten, inserted, deleted,
    duplicated, or garbage appended."""
    data = bytearray(valid)
    for _ in range(draw(st.integers(1, 4))):
        operation = draw(
            st.sampled_from(("truncate", "flip", "overwrite", "insert", "delete", "duplicate", "append"))
        )
        if operation == "truncate":
            data = data[: draw(st.integers(0, len(data)))]
        elif operation == "append" or not data:
            data += draw(st.binary(min_size=1, max_size=32))
        else:
            index = draw(st.integers(0, len(data) - 1))
            if operation == "flip":
                data[index] ^= 1 << draw(st.integers(0, 7))
            elif operation == "overwrite":
                data[index] = draw(st.integers(0, 255))
            elif operation == "insert":
                data[index:index] = draw(st.binary(min_size=1, max_size=16))
            elif operation == "delete":
                del data[index : index + draw(st.integers(1, 16))]
            else:
                length = draw(st.integers(1, 64))
                data[index:index] = data[index : index + length]
    return bytes(data)


def oversized(valid: bytes) -> bytes:
    """A valid JSON message padded with whitespace beyond the 64 KiB limit."""
    return valid + b" " * (MAX_PAYLOAD_BYTES + 1 - len(valid))


def json_payloads(document: dict[str, Any]) -> st.SearchStrategy[bytes]:
    valid = json.dumps(document).encode()
    return st.one_of(
        st.just(valid),
        st.binary(max_size=512),
        byte_mutation(valid),
        json_mutation(document),
        json_mutation(document).flatmap(byte_mutation),
        st.just(oversized(valid)),
        st.just(b"[" * 100_000),
    )


def forms(payload: bytes) -> list[Any]:
    """The payload as each type a decoder accepts: bytes, bytearray, memoryview, and str if it is text."""
    result: list[Any] = [payload, bytearray(payload), memoryview(payload)]
    with contextlib.suppress(UnicodeDecodeError):
        result.append(payload.decode())
    return result


def decoded_or_none(error: type[Exception], decode: Callable[[Any], Any], payload: Any) -> Any:
    """``decode(payload)``, or None when it raised ``error``; any other exception fails the test."""
    try:
        return decode(payload)
    except error:
        return None


DROP_REASON = re.compile(r"^([a-z_]+)(:[A-Za-z0-9_.]{1,48})?$")


def is_drop_reason(reason: object) -> bool:
    """A short machine word: a :class:`DropReason`, and the field after ``:`` when there is one."""
    match = DROP_REASON.match(reason) if isinstance(reason, str) else None
    return match is not None and match.group(1) in {kind.value for kind in DropReason}


def finite(*values: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=np.float64))))


def _pose_is_sane(position: tuple[float, ...], quat: tuple[float, ...]) -> bool:
    return (
        finite(*position, *quat)
        and all(abs(value) <= POSITION_LIMIT_M for value in position)
        and abs(math.sqrt(sum(q * q for q in quat)) - 1.0) <= QUAT_NORM_TOLERANCE
    )


# -- protocol decoders ----------------------------------------------------------------------------


@FUZZ
@given(json_payloads(HEADSET_POSE))
def test_headset_pose_decoder_raises_only_its_error(payload: bytes) -> None:
    for form in forms(payload):
        message = decoded_or_none(HeadsetCodecError, decode_headset_pose, form)
        event(f"decoded: {message is not None}")
        if message is not None:
            assert len(payload) <= MAX_PAYLOAD_BYTES
            assert finite(message.t_device_s)
            assert _pose_is_sane(message.position, message.quat_xyzw)


@FUZZ
@given(json_payloads(BODY_SAMPLE))
def test_body_sample_decoder_raises_only_its_error(payload: bytes) -> None:
    for form in forms(payload):
        message = decoded_or_none(SampleCodecError, decode_body_sample, form)
        if message is not None:
            assert finite(message.t_sender_s)
            assert _pose_is_sane(message.position_in_world, message.quat_xyzw)


@FUZZ
@given(json_payloads(JOYSTICK_SAMPLE))
def test_joystick_sample_decoder_raises_only_its_error(payload: bytes) -> None:
    for form in forms(payload):
        message = decoded_or_none(SampleCodecError, decode_joystick_sample, form)
        if message is not None:
            assert finite(message.t_sender_s, *message.deflection)
            assert all(abs(value) <= DEFLECTION_LIMIT for value in message.deflection)
            assert all(isinstance(button, bool) for button in message.buttons)


@FUZZ
@given(json_payloads(COMMAND_REQUEST) | json_payloads(COMMAND_REPLY))
def test_command_decoders_raise_only_their_error(payload: bytes) -> None:
    for form in forms(payload):
        request = decoded_or_none(CommandCodecError, decode_command_request, form)
        if request is not None:
            assert request.argument is None or 1 <= len(request.argument) <= 64
        reply = decoded_or_none(CommandCodecError, decode_command_reply, form)
        if reply is not None:
            assert isinstance(reply.accepted, bool) and 1 <= len(reply.command) <= 32


@SOME
@given(st.data())
def test_state_and_event_decoders_raise_only_validation_errors(data: st.DataObject) -> None:
    payload = data.draw(json_payloads(state_document()) | json_payloads(EVENT))
    for form in (payload, payload.decode(errors="replace")):
        state = decoded_or_none(StateCodecError, decode_state, form)
        if state is not None:
            assert isinstance(state, StateMessage)
        event = decoded_or_none(ValidationError, decode_event, form)
        if event is not None:
            assert isinstance(event, EventMessage) and finite(event.t)


def test_a_decoded_state_carries_only_finite_numbers() -> None:
    document = state_document()
    text = json.dumps(document).replace(f'"t": {json.dumps(document["t"])}', '"t": NaN', 1)
    assert '"t": NaN' in text
    with pytest.raises(StateCodecError):
        decode_state(text.encode())


def test_the_valid_messages_decode() -> None:
    """The mutations start from messages the decoders accept (else they would test little)."""
    decode_headset_pose(json.dumps(HEADSET_POSE))
    decode_body_sample(json.dumps(BODY_SAMPLE))
    decode_joystick_sample(json.dumps(JOYSTICK_SAMPLE))
    decode_command_request(json.dumps(COMMAND_REQUEST))
    decode_command_reply(json.dumps(COMMAND_REPLY))
    decode_event(encode_event(EventMessage.model_validate(EVENT)))
    decode_state(json.dumps(state_document()).encode())


# -- NatNet ---------------------------------------------------------------------------------------

NATNET_VERSIONS = (NatNetVersion(3, 0), NatNetVersion(3, 1), NatNetVersion(4, 0), NatNetVersion(4, 1))
BODY_ID = 3
f32 = st.floats(width=32) | st.sampled_from((math.nan, math.inf, -math.inf, 3.4e38, -1e-45, 0.0))


def _unit(quat: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    norm = math.sqrt(sum(c * c for c in quat))
    if norm < 1e-3:
        return (0.0, 0.0, 0.0, 1.0)
    x, y, z, w = quat
    return (x / norm, y / norm, z / norm, w / norm)


unit_quats = st.tuples(*[st.floats(-1.0, 1.0)] * 4).map(_unit)


@st.composite
def natnet_frames(draw: st.DrawFn, version: NatNetVersion) -> FrameOfData:
    """A frame with the tracked body (a sane pose, or any float32 incl. NaN / inf) and others."""
    position = draw(
        st.tuples(st.floats(-5, 5, width=32), st.floats(-5, 5, width=32), st.floats(-5, 5, width=32))
    )
    quat = draw(unit_quats)
    if draw(st.booleans()):
        position = draw(st.tuples(f32, f32, f32))
    if draw(st.booleans()):
        quat = draw(st.tuples(f32, f32, f32, f32))
    body = RigidBodyData(BODY_ID, position, quat, 0.0, draw(st.sampled_from((1, 0, 0xFFFF, 0xFFFE))))
    others = draw(
        st.lists(
            st.builds(
                RigidBodyData, st.integers(-5, 5), st.tuples(f32, f32, f32), st.tuples(f32, f32, f32, f32)
            ),
            max_size=2,
        )
    )
    precision = (draw(st.integers(0, 2**32 - 1)), 0) if version.has_section_sizes else (None, None)
    return FrameOfData(
        frame_number=draw(st.integers(0, 2**32 - 1)),
        rigid_bodies=(body, *others) if draw(st.booleans()) else (*others, body),
        timestamp_s=draw(st.floats(width=64)),
        precision_timestamp_s=precision[0],
        precision_timestamp_fraction=precision[1],
        params=draw(st.integers(0, 0xFFFF)),
    )


def natnet_datagrams(version: NatNetVersion) -> st.SearchStrategy[bytes]:
    frame_packets = natnet_frames(version).map(
        lambda frame: encode_packet(MessageId.FRAMEOFDATA, encode_frame_of_data(frame, version))
    )
    model_def = encode_packet(
        MessageId.MODELDEF, encode_model_def(ModelDef((RigidBodyDescription("thorax", BODY_ID),)), version)
    )
    server_info = encode_packet(
        MessageId.SERVERINFO, encode_server_info(ServerInfo("Motive", (3, 1, 0, 0), version))
    )
    header_only = st.tuples(st.integers(0, 0xFFFF), st.integers(0, 0xFFFF), st.binary(max_size=64)).map(
        lambda parts: parts[0].to_bytes(2, "little") + parts[1].to_bytes(2, "little") + parts[2]
    )
    return st.one_of(
        frame_packets,
        frame_packets.flatmap(byte_mutation),
        byte_mutation(model_def),
        byte_mutation(server_info),
        st.binary(max_size=512),
        header_only,
        frame_packets.map(lambda packet: packet + bytes(MAX_PAYLOAD_BYTES)),  # over the 64 KiB limit
    )


@pytest.mark.parametrize("version", NATNET_VERSIONS, ids=str)
@FUZZ
@given(data=st.data())
def test_natnet_decoders_raise_only_their_error(version: NatNetVersion, data: st.DataObject) -> None:
    datagram = data.draw(natnet_datagrams(version))
    for decode in (
        lambda: decode_packet(datagram, version),
        lambda: decode_packet(datagram, None),
        lambda: split_packet(datagram),
        lambda: decode_frame_of_data(datagram[4:], version),
        lambda: decode_model_def(datagram[4:], version),
        lambda: decode_server_info(datagram[4:]),
    ):
        with contextlib.suppress(NatNetDecodeError):
            decode()
    decode_connect(datagram[4:])  # never raises: an odd request asks for the server's own version


def _natnet_source(version: NatNetVersion, by_name: bool, clock: SimulatedClock) -> NatNetBodySource:
    selector: dict[str, Any] = {"rigid_body_name": "thorax"} if by_name else {"rigid_body_id": BODY_ID}
    forced = {"protocol_version": f"{version.major}.{version.minor}"} if by_name else {}
    source = NatNetBodySource(NatNetConfig.model_validate({**selector, **forced}), clock.now)
    if not by_name:  # learn the version from SERVERINFO, as from a real Motive
        info = encode_server_info(ServerInfo("Motive", (3, 1, 0, 0), version))
        source.handle_datagram(encode_packet(MessageId.SERVERINFO, info), "127.0.0.1", clock.now())
    model_def = encode_model_def(ModelDef((RigidBodyDescription("thorax", BODY_ID),)), version)
    source.handle_datagram(encode_packet(MessageId.MODELDEF, model_def), "127.0.0.1", clock.now())
    assert source.packets_dropped == 0
    return source


@pytest.mark.parametrize("version", NATNET_VERSIONS, ids=str)
@FUZZ
@given(data=st.data())
def test_natnet_datagram_handler_never_raises_and_counts_every_drop(
    version: NatNetVersion, data: st.DataObject
) -> None:
    clock = SimulatedClock(10.0)
    source = _natnet_source(version, data.draw(st.booleans(), "by name"), clock)
    for _ in range(data.draw(st.integers(1, 6), "datagrams")):
        datagram = data.draw(natnet_datagrams(version))
        sender = data.draw(st.sampled_from(("127.0.0.1", "127.0.0.1", "127.0.0.2")))
        clock.advance(data.draw(st.floats(0.0, 0.1)))
        received, dropped = source.samples_received, source.packets_dropped
        source.handle_datagram(datagram, sender, clock.now())
        try:
            decode_packet(datagram, source.natnet_version)
            malformed = sender != "127.0.0.1"
        except NatNetDecodeError:
            malformed = True
        if malformed:
            assert (source.samples_received, source.packets_dropped) == (received, dropped + 1)
        event("stored" if source.samples_received > received else "not stored")
        if source.samples_received > received:
            sample = source.latest(clock.now())
            assert sample is not None and sample.receive_time_s == clock.now()
            assert finite(*sample.position_in_world, *sample.quat_xyzw)
            assert abs(float(np.linalg.norm(sample.quat_xyzw)) - 1.0) <= UNIT_QUAT_TOLERANCE * 1.01
    assert source.counters().get("dropped_internal_error", 0) == 0


# -- Zenoh subscribers (through a fake session) -------------------------------------------------------


class FakePayload:
    """Like ``zenoh.ZBytes``: a length and ``to_bytes``; a broken one fails both."""

    def __init__(self, data: bytes, broken: bool = False, claimed_length: int | None = None) -> None:
        self.data, self.broken, self.claimed_length = data, broken, claimed_length

    def __len__(self) -> int:
        if self.broken:
            raise RuntimeError("corrupt payload")
        return len(self.data) if self.claimed_length is None else self.claimed_length

    def to_bytes(self) -> bytes:
        if self.broken:
            raise RuntimeError("corrupt payload")
        return self.data


class FakeSample:
    def __init__(self, kind: Any, payload: Any, key_expr: str = "bodylink/any") -> None:
        self.kind, self.payload, self.key_expr = kind, payload, key_expr


class FakeSubscriber:
    def undeclare(self) -> None:
        return None


class FakeSession:
    """Keeps every callback declared on it; the test calls them as Zenoh's threads would."""

    def __init__(self) -> None:
        self.callbacks: dict[str, Any] = {}
        self.alive_callbacks: dict[str, Any] = {}

    def declare_subscriber(self, key: str, callback: Any) -> FakeSubscriber:
        self.callbacks[key] = callback
        return FakeSubscriber()

    def declare_queryable(self, key: str, callback: Any) -> FakeSubscriber:
        self.callbacks[key] = callback
        return FakeSubscriber()

    def liveliness(self) -> FakeLiveliness:
        return FakeLiveliness(self)


class FakeLiveliness:
    def __init__(self, session: FakeSession) -> None:
        self._session = session

    def declare_subscriber(self, key: str, callback: Any, history: bool = False) -> FakeSubscriber:
        self._session.alive_callbacks[key] = callback
        return FakeSubscriber()


@pytest.fixture(scope="module")
def zenoh_kinds() -> tuple[Any, Any]:
    zenoh = pytest.importorskip("zenoh", reason="the zenoh extra is not installed")
    return zenoh.SampleKind.PUT, zenoh.SampleKind.DELETE


def _context(clock: SimulatedClock, session: FakeSession) -> AdapterContext:
    return AdapterContext(now_s=clock.now, zenoh_session=lambda: session)


def zenoh_deliveries(document: dict[str, Any]) -> st.SearchStrategy[tuple[str, bytes]]:
    """(how the sample arrives, payload): PUT, DELETE, a broken ZBytes, or one claiming > 64 KiB."""
    return st.tuples(
        st.sampled_from(("put", "put", "put", "put", "delete", "broken", "oversized")),
        json_payloads(document) | st.just(json.dumps(document).encode()),
    )


def _deliver(callback: Any, kinds: tuple[Any, Any], how: str, payload: bytes) -> None:
    put, delete = kinds
    if how == "broken":
        callback(FakeSample(put, FakePayload(payload, broken=True)))
    elif how == "oversized":
        callback(FakeSample(put, FakePayload(payload, claimed_length=MAX_PAYLOAD_BYTES + 1)))
    else:
        callback(FakeSample(put if how == "put" else delete, FakePayload(payload)))


@SOME
@given(data=st.data())
def test_hololens_callbacks_never_raise_and_count_every_drop(
    zenoh_kinds: tuple[Any, Any], data: st.DataObject
) -> None:
    clock, session = SimulatedClock(3.0), FakeSession()
    source = HoloLensBodySource(HoloLensConfig(), _context(clock, session))
    source.open()
    keys = Keys()
    on_pose, on_alive = session.callbacks[keys.headset_pose], session.alive_callbacks[keys.headset_alive]
    for _ in range(data.draw(st.integers(1, 5), "samples")):
        how, payload = data.draw(zenoh_deliveries(HEADSET_POSE))
        clock.advance(0.01)
        before = (source.received, source.dropped, source.lost_poses)
        _deliver(on_pose, zenoh_kinds, how, payload)
        after = (source.received, source.dropped, source.lost_poses)
        if how == "delete":
            assert after == before
        else:
            assert sum(after) == sum(before) + 1, "every payload is stored, dropped or counted as lost"
        if how in ("broken", "oversized"):
            assert after[1] == before[1] + 1
        if after[1] > before[1]:
            assert is_drop_reason(source.last_drop_reason), source.last_drop_reason
            if how == "oversized":
                assert source.last_drop_reason == DropReason.OVERSIZED
        event("stored" if after[0] > before[0] else "not stored")
        if after[0] > before[0]:
            sample = source.latest(clock.now())
            assert sample is not None and sample.receive_time_s == clock.now()
            assert finite(*sample.position_in_world, *sample.quat_xyzw)
            assert abs(float(np.linalg.norm(sample.quat_xyzw)) - 1.0) <= 1e-9
        odd_alive = data.draw(st.sampled_from((None, object(), FakeSample(zenoh_kinds[0], None, "k"))))
        on_alive(odd_alive)  # liveliness: status only, must not raise either
        assert source.health(clock.now()) in (None, "no_headset", "tracking_lost", "relocalized")
    source.close()


@SOME
@given(data=st.data(), joystick=st.booleans())
def test_bridge_callbacks_never_raise_and_count_every_drop(
    zenoh_kinds: tuple[Any, Any], data: st.DataObject, joystick: bool
) -> None:
    clock, session = SimulatedClock(3.0), FakeSession()
    context = _context(clock, session)
    source: BridgedBodySource | BridgedJoystickSource
    if joystick:
        source = BridgedJoystickSource(ZenohJoystickInputConfig(), context)
    else:
        source = BridgedBodySource(ZenohBodyInputConfig(), context)
    source.open()
    callback = session.callbacks[source.key]
    for _ in range(data.draw(st.integers(1, 5), "samples")):
        how, payload = data.draw(zenoh_deliveries(JOYSTICK_SAMPLE if joystick else BODY_SAMPLE))
        clock.advance(0.01)
        before = (source.received, source.dropped)
        _deliver(callback, zenoh_kinds, how, payload)
        after = (source.received, source.dropped)
        assert sum(after) == sum(before) + (0 if how == "delete" else 1)
        if after[1] > before[1]:
            assert is_drop_reason(source.last_drop_reason), source.last_drop_reason
        event("stored" if after[0] > before[0] else "not stored")
        if after[0] > before[0]:
            sample = source.latest(clock.now())
            assert sample is not None and sample.receive_time_s == clock.now()
            if isinstance(source, BridgedJoystickSource):
                assert finite(*sample.deflection)  # type: ignore[union-attr]
            else:
                assert finite(*sample.position_in_world, *sample.quat_xyzw)  # type: ignore[union-attr]
                assert abs(float(np.linalg.norm(sample.quat_xyzw)) - 1.0) <= 1e-9  # type: ignore[union-attr]
    source.close()


# -- the command server's queryables ----------------------------------------------------------------


class FakeQuery:
    """Like ``zenoh.Query``: key, payload, ``reply`` (may fail: the querier left) and ``drop``."""

    def __init__(self, key: Any, payload: Any, reply_fails: bool) -> None:
        self.key_expr, self.payload, self.reply_fails = key, payload, reply_fails
        self.replies: list[tuple[str, bytes]] = []
        self.drops = 0

    def reply(self, key: str, payload: bytes) -> None:
        if self.reply_fails:
            raise RuntimeError("querier gone")
        self.replies.append((key, payload))

    def drop(self) -> None:
        self.drops += 1


@pytest.fixture(scope="module")
def command_server() -> Iterator[tuple[FakeSession, CommandQueue, CommandServer]]:
    session, queue = FakeSession(), CommandQueue()
    server = CommandServer(session, Keys(), queue, reply_timeout_s=1.0)
    yield session, queue, server
    server.close()


@pytest.mark.realtime  # the replier thread, waited for in wall time
@SOME
@given(
    name=st.sampled_from(COMMANDS),
    key=st.sampled_from(("exact", "exact", "exact", "wildcard", "other", "not a string")),
    payload=st.none() | json_payloads(COMMAND_REQUEST) | st.just(b""),
    broken=st.booleans(),
    reply_fails=st.booleans(),
)
def test_command_callbacks_never_raise_and_answer_every_query_once(
    command_server: tuple[FakeSession, CommandQueue, CommandServer],
    name: str,
    key: str,
    payload: bytes | None,
    broken: bool,
    reply_fails: bool,
) -> None:
    session, queue, server = command_server
    exact = Keys().command(name)
    query_key: Any = {"exact": exact, "wildcard": "bodylink/cmd/*", "other": "bodylink/cmd/armx"}.get(key, 42)
    query = FakeQuery(query_key, None if payload is None else FakePayload(payload, broken), reply_fails)
    errors, answered = server.errors, server.answered
    session.callbacks[exact](query)  # must not raise
    for request in queue.drain():  # the loop's side: answer everything submitted
        assert request.name == name and request.origin == "zenoh"
        request.answer(CommandReply(True, "armed"))
    wait_until(lambda: query.drops > 0, "every query dropped (closed) in the end", poll_s=0.0005)
    assert len(query.replies) <= 1
    for reply_key, reply_payload in query.replies:
        assert reply_key == exact
        reply = decode_command_reply(reply_payload)
        event(f"accepted: {reply.accepted}")
        assert reply.command == name
        if key != "exact" or (broken and payload is not None):
            assert not reply.accepted and reply.reason == "bad_request"
    wait_until(lambda: server.answered + server.errors > answered + errors, "the answer", poll_s=0.0005)
    if reply_fails:
        assert not query.replies


# -- the SpaceMouse reader on arbitrary HID reports -------------------------------------------------------


@SOME
@given(
    reports=st.lists(
        st.binary(max_size=80)
        | st.tuples(st.integers(0, 4), st.binary(max_size=12)).map(lambda part: bytes([part[0]]) + part[1]),
        min_size=1,
        max_size=12,
    ),
    pad=st.booleans(),
)
def test_spacemouse_reader_survives_arbitrary_reports(reports: list[bytes], pad: bool) -> None:
    pytest.importorskip("pyspacemouse", reason="the spacemouse extra is not installed")
    from kit.spacemouse_fakes import StandInHidBus, StandInHidDevice

    from adapters.spacemouse.config import SpaceMouseConfig
    from adapters.spacemouse.device import SpaceMouseSource

    clock = SimulatedClock(5.0)
    device = StandInHidDevice(pad_to_buffer=pad)
    source = SpaceMouseSource(
        SpaceMouseConfig(), AdapterContext(now_s=clock.now), enumerate_hid=StandInHidBus(device).enumerate,
        start_reader=False,
    )  # fmt: skip
    source.open()
    try:
        for report in reports:
            device.send(report)
            clock.advance(0.004)
            source.poll_once()  # must not raise
            sample = source.latest(clock.now())
            event("sample" if sample is not None else "no sample")
            if sample is not None:
                assert finite(*sample.deflection) and bool(np.all(np.abs(sample.deflection) <= 1.0))
                assert all(isinstance(button, bool) for button in sample.buttons)
                assert sample.receive_time_s <= clock.now()
            assert source.health(clock.now()) in (None, "stuck")
    finally:
        source.close()


# -- the MCAP reader ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("recording") / "valid.mcap"
    state = StateMessage.model_validate(state_document())
    now = [0.0]
    with Recorder(str(path), 0.02, lambda: now[0]) as recorder:
        for seq in range(12):
            now[0] = 0.01 * seq
            recorder.write_state(state.model_copy(update={"seq": seq, "t": now[0]}), now[0])
            if seq % 4 == 1:
                recorder.write_event("status", f"tick {seq}", now[0])
    data = path.read_bytes()
    assert read_recording(path).complete
    return data


@SOME
@given(data=st.data())
def test_mcap_reader_never_raises_on_damaged_files(
    recording: bytes, tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    content = data.draw(
        st.one_of(
            st.binary(max_size=512),
            st.binary(max_size=512).map(lambda tail: MAGIC + tail),
            byte_mutation(recording),
            st.integers(0, len(recording)).map(lambda cut: recording[:cut]),
            st.just(recording),
        )
    )
    path = tmp_path_factory.mktemp("damaged") / "fuzz.mcap"
    path.write_bytes(content)
    read = read_recording(path)  # must not raise
    event(f"complete: {read.complete}, states > 0: {bool(read.states)}")
    assert read.size_bytes == len(content)
    if content == recording:
        assert read.complete and len(read.states) == 12
    if read.complete:
        assert read.error is None and read.error_offset is None
    else:
        assert read.error
        assert read.error_offset is None or 0 <= read.error_offset <= len(content)
    assert all(isinstance(state, StateMessage) for state in read.states)
    assert len(read.states) <= 12
    read_recording(path, decode=False)


def test_mcap_reader_on_a_missing_file(tmp_path: Path) -> None:
    read = read_recording(tmp_path / "absent.mcap")
    assert not read.complete and read.error and read.error_offset is None
