"""Failure modes of inbound messages (issue 8, items 4 and 5): coerced types, Unity's JSON, silent drops.

Over real Zenoh (peer sessions on loopback, scouting off), against the real adapters:

- a headset that writes numbers as strings or booleans as numbers: every such message is dropped,
  counted, named in ``last_drop_reason`` (``wrong_type:position``) and logged at WARNING; a burst
  of 1000 costs a bounded number of log lines, and the lines account for every drop;
- a Unity app (``JsonUtility``: every field written, ``""`` for a string never set, ``0`` for a
  counter never set, floats widened from single precision) is accepted and converted, through the
  real adapter and through the whole daemon, which arms on it only with the liveliness token;
- the same strictness for the bridged samples and the command requests (a Unity stop request with
  ``"argument": ""`` is a stop, not a bad request);
- hypothesis: no inbound model takes a string or a bool where a number is expected, nor a number
  where a bool is; a JSON integer is a valid float.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import threading
from collections.abc import Callable, Iterator
from typing import Any, Literal

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from kit.failure_helpers import HeadsetRig, LoopRun, wait_in_lockstep
from kit.realtime import wait_until
from kit.zenoh_loopback import hermetic_config, loopback_endpoint
from numpy.testing import assert_allclose
from pydantic import Field

from adapters.bridge.config import ZenohBodyInputConfig, ZenohJoystickInputConfig
from adapters.bridge.subscriber import BridgedBodySource, BridgedJoystickSource
from adapters.hololens.config import HoloLensConfig, TransformConfig
from adapters.hololens.subscriber import HoloLensBodySource
from adapters.registry import AdapterContext
from adapters.zenoh_input import DROP_SUMMARY_INTERVAL_S
from apps.fake_headset import FakeHeadset, json_utility_payload
from common.rotations import quat_to_matrix
from daemon.clock import SimulatedClock
from daemon.commands.queue import CommandQueue, CommandReply
from daemon.commands.zenoh_server import CommandServer
from protocol.codec import CodecError, InboundMessage
from protocol.commands import CommandRequestMessage, decode_command_reply, decode_command_request
from protocol.gaze import HeadsetGazeMessage, decode_headset_gaze
from protocol.headset import HeadsetPoseMessage, decode_headset_pose
from protocol.keys import Keys
from protocol.samples import (
    BodySampleMessage,
    JoystickSampleMessage,
    decode_body_sample,
    decode_joystick_sample,
)
from protocol.schemas import message_schemas

pytestmark = pytest.mark.slow  # Zenoh sessions

zenoh = pytest.importorskip("zenoh")

PREFIX = "fmmsg"
DROP_LOGGER = "adapters.zenoh_input"

# What Unity's JsonUtility.ToJson writes for the README's C# HeadsetPose class: a head 0.3 m ahead,
# 0.1 m right and 1.6 m up in Unity's axes (X right, Y up, Z forward), turned 30 deg about Unity's
# Y, tracking and world_anchor_id never set (""), relocalization_count never set (0). The README
# shows this text; the test keeps it honest.
UNITY_JSON = (
    b'{"schema_version":1,"t_device_s":1234.5678,"frame":"unity_left_handed",'
    b'"position":[0.10000000149011612,1.600000023841858,0.30000001192092896],'
    b'"quat_xyzw":[0.0,0.258819043636322,0.0,0.9659258127212524],'
    b'"tracking":"","world_anchor_id":"","relocalization_count":0,"frame_number":17}'
)
# The same head in the right-handed W_AR (x forward, y left, z up): (z, -x, y), and a 30 deg turn
# about Unity's up is -30 deg about z (Unity's positive turn is to the right).
UNITY_HEAD_POSITION = (0.3, -0.1, 1.6)
UNITY_HEAD_YAW_DEG = -30.0


def yaw_quat(angle_deg: float) -> tuple[float, float, float, float]:
    half = math.radians(angle_deg) / 2.0
    return (0.0, 0.0, math.sin(half), math.cos(half))


REGISTRATION = TransformConfig(position_m=(1.0, 2.0, 0.0), quat_xyzw=yaw_quat(90.0))


def headset_document(**overrides: Any) -> dict[str, Any]:
    document: dict[str, Any] = {
        "schema_version": 1,
        "t_device_s": 12.5,
        "frame": "right_handed_z_up",
        "position": [0.1, 0.2, 1.6],
        "quat_xyzw": [0.0, 0.0, 0.0, 1.0],
        "tracking": "tracked",
        "world_anchor_id": "anchor-1",
        "relocalization_count": 0,
        "frame_number": 3,
    }
    document.update(overrides)
    return document


def body_document(**overrides: Any) -> dict[str, Any]:
    document: dict[str, Any] = {
        "schema_version": 1,
        "t_sender_s": 5120.0134,
        "frame_number": 88412,
        "position_in_world": [0.9, -0.1, 1.3],
        "quat_xyzw": [0.0, 0.0, 0.0, 1.0],
        "health": "occluded",
    }
    document.update(overrides)
    return document


def joystick_document(**overrides: Any) -> dict[str, Any]:
    document: dict[str, Any] = {
        "schema_version": 1,
        "t_sender_s": 12.5,
        "deflection": [0.1, -0.2, 0.3],
        "buttons": [True, False],
        "health": "unplugged",
    }
    document.update(overrides)
    return document


def raw(document: dict[str, Any]) -> bytes:
    return json.dumps(document).encode()


def drop_lines(caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.name == DROP_LOGGER and r.levelno == logging.WARNING]


# -- fixtures: the daemon's session, the headset adapter on it, a headset app --------------------------


@pytest.fixture
def endpoint() -> str:
    return loopback_endpoint()


@pytest.fixture
def clock() -> SimulatedClock:
    return SimulatedClock(start_s=100.0)


@pytest.fixture
def daemon_session(endpoint: str) -> Iterator[Any]:
    session = zenoh.open(hermetic_config(listen=[endpoint]))
    yield session
    session.close()


@pytest.fixture
def context(daemon_session: Any, clock: SimulatedClock) -> AdapterContext:
    return AdapterContext(now_s=clock.now, key_prefix=PREFIX, zenoh_session=lambda: daemon_session)


@pytest.fixture
def source(context: AdapterContext) -> Iterator[HoloLensBodySource]:
    adapter = HoloLensBodySource(HoloLensConfig(headset_world_in_world=REGISTRATION), context)
    adapter.open()
    yield adapter
    adapter.close()


@pytest.fixture
def headset(endpoint: str, source: HoloLensBodySource) -> Iterator[FakeHeadset]:
    with FakeHeadset(connect=[endpoint], key_prefix=PREFIX, frame="unity_left_handed") as app:
        wait_until(lambda: source.health(0.0) != "no_headset", "the headset's liveliness token")
        yield app


@pytest.fixture
def peer_session(endpoint: str, daemon_session: Any) -> Iterator[Any]:
    """Another peer on the daemon's endpoint (a bridge, a command client, a blocking sender)."""
    session = zenoh.open(hermetic_config(connect=[endpoint]))
    yield session
    session.close()


def blocking_publisher(session: Any, key: str) -> Any:
    """A publisher on ``key`` with BLOCK congestion control (the tests count every message that
    reaches the adapter; a real sender uses DROP), once the daemon's subscriber is known to it."""
    publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    wait_until(lambda: bool(publisher.matching_status.matching), f"the route to {key}")
    return publisher


def publish_until_dropped(source: Any, publish: Callable[[], object]) -> None:
    """Publish one payload and wait until the adapter has dropped it (one more in ``dropped``)."""
    before = source.dropped
    publish()
    wait_until(lambda: source.dropped > before, "the drop")
    assert source.dropped == before + 1


# -- the headset: coerced types ----------------------------------------------------------------------

COERCED_HEADSET_FIELDS: list[tuple[str, Any]] = [
    ("position", ["0.1", "0.2", "1.6"]),  # numbers as strings
    ("position", [True, False, True]),  # booleans as numbers: once taken for (1, 0, 1)
    ("quat_xyzw", ["0", "0", "0", "1"]),
    ("t_device_s", "12.5"),
    ("t_device_s", True),
    ("frame_number", True),
    ("frame_number", 3.0),  # a counter is an integer
    ("relocalization_count", "0"),
    ("schema_version", True),  # a Literal alone would take true for 1
    ("schema_version", 1.0),
    ("schema_version", "1"),
]


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
def test_fm_headset_coerced_types_are_dropped_counted_named_and_logged(
    source: HoloLensBodySource, headset: FakeHeadset, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger=DROP_LOGGER)
    assert source.last_drop_reason is None
    for field, value in COERCED_HEADSET_FIELDS:
        payload = raw(headset_document(**{field: value}))
        publish_until_dropped(source, lambda payload=payload: headset.publish_raw(payload))
        assert source.last_drop_reason == f"wrong_type:{field}", (field, value)
    assert source.received == 0 and source.latest(0.0) is None  # none of them became a pose
    # The first drop of a kind is a WARNING at once, naming the adapter and the reason; the others
    # (same kind, same instant on the daemon clock) wait for the summary line.
    [line] = drop_lines(caplog)
    assert "hololens" in line.getMessage() and "wrong_type:position" in line.getMessage()
    # A valid message still gets through afterwards; the reason of the last drop stays.
    headset.publish_raw(raw(headset_document()))
    wait_until(lambda: source.received == 1, "the valid pose")
    assert source.last_drop_reason == "wrong_type:schema_version"


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
def test_fm_headset_drop_log_is_rate_limited_and_accounts_for_every_drop(
    source: HoloLensBodySource,
    headset: FakeHeadset,
    peer_session: Any,
    clock: SimulatedClock,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING, logger=DROP_LOGGER)
    # The app's own publisher drops under a burst (DROP, as a pose stream should): this one blocks,
    # so every message of the burst reaches the adapter.
    publisher = blocking_publisher(peer_session, Keys(PREFIX).headset_pose)
    bad = raw(headset_document(position=[True, False, True]))
    burst, step_s = 1000, 0.05  # 50 s of daemon time while the burst arrives
    for _ in range(burst):
        publisher.put(bad)
        clock.advance(step_s)
    # Lossless (BLOCK): every message comes, so wait for all of them, however slowly they come.
    wait_until(lambda: source.dropped >= burst, "the burst", 10.0)
    assert source.dropped == burst
    lines = drop_lines(caplog)
    # One line for the first drop, then at most one per interval of daemon time (and one at the edge).
    assert 1 <= len(lines) <= 2 + int(burst * step_s / DROP_SUMMARY_INTERVAL_S)
    # A drop after a quiet interval is reported at once, with the count of every drop not yet logged.
    clock.advance(DROP_SUMMARY_INTERVAL_S)
    publish_until_dropped(source, lambda: headset.publish_raw(bad))
    lines = drop_lines(caplog)
    first, *summaries = lines
    assert first.args is not None and first.args[1] == "wrong_type:position"
    assert summaries, "a summary line after the interval"
    counts = [int(line.args[1]) for line in summaries]  # type: ignore[index]
    assert 1 + sum(counts) == source.dropped, "the log lines account for every drop"
    assert all("wrong_type:position" in line.getMessage() for line in summaries)
    # A new kind of drop is named at once, whatever the interval.
    publish_until_dropped(source, lambda: headset.publish_raw(b"{not json"))
    assert len(drop_lines(caplog)) == len(lines) + 1
    assert source.last_drop_reason == "invalid_json"
    assert "invalid_json" in drop_lines(caplog)[-1].getMessage()


# -- the headset: Unity's own JSON -------------------------------------------------------------------


def assert_is_the_unity_head(sample: Any) -> None:
    # W_AR is yawed 90 deg in W and offset by (1, 2, 0): (x, y, z) -> (1 - y, 2 + x, z).
    x, y, z = UNITY_HEAD_POSITION
    assert_allclose(sample.position_in_world, [1.0 - y, 2.0 + x, z], atol=1e-6)
    expected = quat_to_matrix(yaw_quat(90.0 + UNITY_HEAD_YAW_DEG))
    assert_allclose(quat_to_matrix(sample.quat_xyzw), expected, atol=1e-6)


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
def test_fm_unity_json_utility_message_is_accepted_and_converted(
    source: HoloLensBodySource, headset: FakeHeadset, clock: SimulatedClock
) -> None:
    clock.advance(0.5)
    headset.publish_raw(UNITY_JSON)
    wait_until(lambda: source.received == 1, "the Unity pose")
    sample = source.latest(clock.now())
    assert sample is not None
    assert_is_the_unity_head(sample)
    assert sample.receive_time_s == 100.5 and sample.frame_number == 17
    assert (source.dropped, source.last_drop_reason) == (0, None)
    assert source.health(clock.now()) is None  # tracking "" is "not given": tracked
    # relocalization_count 0 with world_anchor_id "" is a world the adapter follows: a count of 1 is
    # a re-localisation.
    moved = UNITY_JSON.replace(b'"relocalization_count":0', b'"relocalization_count":1')
    headset.publish_raw(moved)
    wait_until(lambda: source.received == 2, "the pose in the re-localised world")
    assert source.relocalizations == 1 and source.health(clock.now()) == "relocalized"


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
def test_fm_the_fake_headset_in_unity_dialect_is_accepted(endpoint: str, source: HoloLensBodySource) -> None:
    with FakeHeadset(
        connect=[endpoint], key_prefix=PREFIX, json_utility=True, clock=lambda: 1234.5678
    ) as app:
        wait_until(lambda: source.health(0.0) != "no_headset", "the headset's liveliness token")
        message = app.message(UNITY_HEAD_POSITION, yaw_quat(UNITY_HEAD_YAW_DEG), tracking=None)
        assert json.loads(json_utility_payload(message)).keys() == json.loads(UNITY_JSON).keys()
        before = source.received
        app.publish_pose(UNITY_HEAD_POSITION, yaw_quat(UNITY_HEAD_YAW_DEG), tracking=None)
        wait_until(lambda: source.received > before, "the Unity-dialect pose")
    sample = source.latest(0.0)
    assert sample is not None
    assert_is_the_unity_head(sample)
    assert source.dropped == 0


def test_a_json_integer_is_a_valid_float_but_a_string_or_bool_is_not() -> None:
    whole = decode_headset_pose(raw(headset_document(t_device_s=12, quat_xyzw=[0, 0, 0, 1])))
    assert whole.t_device_s == 12.0 and isinstance(whole.t_device_s, float)
    assert whole.quat_xyzw == (0.0, 0.0, 0.0, 1.0) and all(isinstance(q, float) for q in whole.quat_xyzw)
    for value in ("12.5", True, "1.0"):
        with pytest.raises(CodecError) as refused:
            decode_headset_pose(raw(headset_document(t_device_s=value)))
        assert refused.value.reason == "wrong_type:t_device_s"


@pytest.mark.parametrize(
    ("overrides", "reason"),
    [
        ({"position": {"x": 0.1, "y": 1.6, "z": 0.3}}, "wrong_type:position"),  # a Vector3 field
        ({"quat_xyzw": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}, "wrong_type:quat_xyzw"),
        ({"frame": ""}, "bad_value:frame"),  # a required string never set is not "not given"
        ({"rotation": [0.0, 0.0, 0.0, 1.0]}, "unknown_field:rotation"),  # a field of another class
        ({"tracking": "Tracking"}, "bad_value:tracking"),
        ({"position": [0.1, 1.6]}, "wrong_length:position"),
        ({"quat_xyzw": [0.0, 0.0, 0.0, 2.0]}, "not_unit:quat_xyzw"),
        ({"position": [0.0, 0.0, 1e6]}, "out_of_range:position"),
        ({"frame_number": -1}, "out_of_range:frame_number"),
        ({"world_anchor_id": "a" * 129}, "wrong_length:world_anchor_id"),
    ],
)
def test_unity_mistakes_are_refused_by_name(overrides: dict[str, Any], reason: str) -> None:
    document = json.loads(UNITY_JSON)
    document.update(overrides)
    with pytest.raises(CodecError) as refused:
        decode_headset_pose(raw(document))
    assert refused.value.reason == reason


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"{not json", "invalid_json"),
        (b"\xff\xfe", "invalid_json"),
        (b"[1, 2, 3]", "wrong_type"),
        (b'{"schema_version": 1, "t_device_s": NaN}', "non_finite:t_device_s"),
        (b'{"schema_version": 1}', "missing_field:t_device_s"),
        (b" " * (70 * 1024), "oversized"),
        # A sender's key becomes a short word: at most 48 characters, nothing a terminal interprets.
        (raw(headset_document(**{"k\ney\x1b[31m" + "x" * 100: 1})), "unknown_field:k_ey__31m" + "x" * 39),
    ],
)
def test_drop_reasons_are_short_machine_words(payload: bytes, reason: str) -> None:
    with pytest.raises(CodecError) as refused:
        decode_headset_pose(payload)
    assert refused.value.reason == reason


# -- the daemon on a Unity headset: arming needs the liveliness token ----------------------------------


def test_fm_arming_on_a_unity_headset_needs_its_liveliness_token(endpoint: str) -> None:
    with (
        LoopRun.start(HeadsetRig.config(endpoint)) as run,
        FakeHeadset(
            connect=[endpoint], key_prefix=HeadsetRig.PREFIX, json_utility=True, liveliness=False
        ) as app,
    ):
        source = run.pipeline.inputs.body

        def feed(now_s: float) -> None:  # one Unity pose per tick, W_AR = W, standing still
            received = source.received
            app.publish_pose((0.6, 0.0, 0.4), (0.0, 0.0, 0.0, 1.0), tracking=None)
            wait_in_lockstep(lambda: source.received > received, "the Unity pose")

        def token() -> None:
            app.set_alive(True)
            wait_in_lockstep(lambda: source.health(0.0) != "no_headset", "the liveliness token")

        run.every_tick.append(feed)
        run.arm_at(0.2)  # poses fresh, no token: refused
        run.at(0.3, token)
        run.arm_at(0.6)
        run.run(0.8)

    replies = [request.reply for _, request in run.requests]
    assert [(reply.accepted, reply.reason) for reply in replies if reply is not None] == [
        (False, "body_no_headset"),
        (True, None),
    ]
    before = run.between(0.1, 0.29)
    assert before and all(s.status == "disarmed" and s.sources.body.health == "no_headset" for s in before)
    assert source.dropped == 0, "every Unity message was accepted"
    assert run.states[-1].t >= 0.6 and any(s.status == "armed" for s in run.between(0.6))


# -- the bridge ------------------------------------------------------------------------------------------


@pytest.fixture
def bridge_sources(context: AdapterContext) -> Iterator[tuple[BridgedBodySource, BridgedJoystickSource]]:
    body = BridgedBodySource(ZenohBodyInputConfig(name="motive"), context)
    joystick = BridgedJoystickSource(ZenohJoystickInputConfig(name="mouse"), context)
    body.open()
    joystick.open()
    yield body, joystick
    body.close()
    joystick.close()


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
def test_fm_bridge_coerced_types_are_dropped_counted_named_and_logged(
    bridge_sources: tuple[BridgedBodySource, BridgedJoystickSource],
    peer_session: Any,
    clock: SimulatedClock,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING, logger=DROP_LOGGER)
    body, joystick = bridge_sources
    body_out, joystick_out = (
        blocking_publisher(peer_session, body.key),
        blocking_publisher(peer_session, joystick.key),
    )
    cases: list[tuple[Any, Any, dict[str, Any], str]] = [
        (
            body,
            body_out,
            body_document(position_in_world=["0.9", "-0.1", "1.3"]),
            "wrong_type:position_in_world",
        ),
        (body, body_out, body_document(t_sender_s="5120.0134"), "wrong_type:t_sender_s"),
        (body, body_out, body_document(frame_number=True), "wrong_type:frame_number"),
        (body, body_out, body_document(schema_version=True), "wrong_type:schema_version"),
        (body, body_out, body_document(health=0), "wrong_type:health"),
        (body, body_out, body_document(extra=1), "unknown_field:extra"),
        (joystick, joystick_out, joystick_document(buttons=[1, 0]), "wrong_type:buttons"),
        (joystick, joystick_out, joystick_document(buttons=["true"]), "wrong_type:buttons"),
        (joystick, joystick_out, joystick_document(deflection=[True, 0.0, 0.0]), "wrong_type:deflection"),
        (joystick, joystick_out, joystick_document(deflection=[0.0, 2.0, 0.0]), "out_of_range:deflection"),
    ]
    for target, publisher, document, reason in cases:
        publish_until_dropped(
            target, lambda publisher=publisher, document=document: publisher.put(raw(document))
        )
        assert target.last_drop_reason == reason, document
    assert body.received == joystick.received == 0
    messages = [line.getMessage() for line in drop_lines(caplog)]
    assert any(body.key in m and "wrong_type:position_in_world" in m for m in messages)
    assert any(joystick.key in m and "wrong_type:buttons" in m for m in messages)
    assert any("unknown_field:extra" in m for m in messages) and any("out_of_range" in m for m in messages)
    # What a Unity sender writes for a health it never set is "not given": a healthy sample.
    body_out.put(raw(body_document(health="")))
    wait_until(lambda: body.received == 1, "the sample with health ''")
    assert body.health(clock.now()) is None
    joystick_out.put(raw(joystick_document(health="")))
    wait_until(lambda: joystick.received == 1, "the joystick sample with health ''")
    assert joystick.health(clock.now()) is None


# -- the command requests -------------------------------------------------------------------------------


class AnsweringLoop:
    """Answers every queued command as accepted (the daemon's loop in miniature), keeping them."""

    def __init__(self, queue: CommandQueue) -> None:
        self.queue = queue
        self.handled: list[tuple[str, str | None]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.001):
            for request in self.queue.drain():
                self.handled.append((request.name, request.argument))
                request.answer(CommandReply(True, "stopping" if request.name == "stop" else "disarmed"))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


@pytest.mark.realtime  # Zenoh sessions, waits in wall time, a loop thread
def test_fm_command_requests_are_strict_and_a_unity_stop_is_a_stop(
    daemon_session: Any, peer_session: Any
) -> None:
    queue = CommandQueue()
    loop = AnsweringLoop(queue)
    server = CommandServer(daemon_session, Keys(PREFIX), queue, reply_timeout_s=2.0)
    keys = Keys(PREFIX)

    def replies(name: str, payload: bytes) -> list[Any]:
        answers = peer_session.get(keys.command(name), payload=payload, timeout=3.0)
        return [
            decode_command_reply(answer.ok.payload.to_bytes()) for answer in answers if answer.ok is not None
        ]

    def query(name: str, payload: bytes) -> tuple[bool, str | None]:
        [reply] = replies(name, payload)
        return reply.accepted, reply.reason

    try:
        wait_until(lambda: bool(replies("disarm", b"")), "the command server")
        for name, payload in [
            ("mode", b'{"schema_version": 1, "argument": 1}'),
            ("mode", b'{"schema_version": 1, "argument": true}'),
            ("stop", b'{"schema_version": true}'),
            ("stop", b'{"schema_version": "1"}'),
            ("stop", b'{"schema_version": 1.0}'),
        ]:
            assert query(name, payload) == (False, "bad_request"), payload
        assert server.bad_requests == 5
        # What JsonUtility writes for a C# request class with its argument never set:
        assert query("stop", b'{"schema_version":1,"argument":""}') == (True, None)
        assert loop.handled[-1] == ("stop", None)
        assert decode_command_request(b'{"schema_version":1,"argument":"body"}').argument == "body"
    finally:
        server.close()
        loop.close()


# -- every inbound model: the same strict rules ------------------------------------------------------------

INBOUND: dict[str, tuple[type[InboundMessage], Callable[[bytes], Any], dict[str, Any]]] = {
    "HeadsetPoseMessage": (HeadsetPoseMessage, decode_headset_pose, headset_document()),
    "HeadsetGazeMessage": (
        HeadsetGazeMessage,
        decode_headset_gaze,
        {
            "schema_version": 1,
            "t_device_s": 12.5,
            "frame": "unity_left_handed",
            "origin": [0.1, 1.6, 0.3],
            "direction": [0.0, -0.2, 0.98],
            "tracking": "tracked",
            "frame_number": 7,
        },
    ),
    "BodySampleMessage": (BodySampleMessage, decode_body_sample, body_document()),
    "JoystickSampleMessage": (JoystickSampleMessage, decode_joystick_sample, joystick_document()),
    "CommandRequestMessage": (
        CommandRequestMessage,
        decode_command_request,
        {"schema_version": 1, "argument": "body"},
    ),
}


def test_every_message_the_daemon_takes_derives_from_the_strict_base() -> None:
    inbound_titles = {
        entry["schema"]["title"] for entry in message_schemas().values() if "-> daemon" in entry["direction"]
    }
    assert inbound_titles == set(INBOUND), "a new inbound message needs its place in this test"
    for model, decode, document in INBOUND.values():
        assert issubclass(model, InboundMessage)
        assert model.model_config.get("strict") is True
        decode(raw(document))  # the documents below are valid messages


def test_the_strict_base_refuses_a_model_that_forgets_a_rule() -> None:
    with pytest.raises(TypeError, match="EmptyIsNone"):

        class PlainOptionalText(InboundMessage):
            name: str | None = None

    with pytest.raises(TypeError, match="EmptyIsNone"):

        class ConstrainedAfterTheLeniency(InboundMessage):
            name: str | None = Field(None, min_length=1)

    with pytest.raises(TypeError, match="ExactInt"):

        class PlainVersion(InboundMessage):
            schema_version: Literal[1] = 1


def _leaves(value: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple[Any, ...], Any]]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _leaves(item, (*path, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from _leaves(item, (*path, index))
    else:
        yield path, value


def _replaced(document: dict[str, Any], path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    changed = copy.deepcopy(document)
    parent: Any = changed
    for step in path[:-1]:
        parent = parent[step]
    parent[path[-1]] = value
    return changed


def _number_leaves(document: dict[str, Any]) -> list[tuple[Any, ...]]:
    return [p for p, v in _leaves(document) if isinstance(v, int | float) and not isinstance(v, bool)]


def _bool_leaves(document: dict[str, Any]) -> list[tuple[Any, ...]]:
    return [p for p, v in _leaves(document) if isinstance(v, bool)]


numeric_text = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.text(max_size=8),
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_no_inbound_model_takes_a_string_or_bool_for_a_number(data: st.DataObject) -> None:
    name = data.draw(st.sampled_from(sorted(INBOUND)), "model")
    _, decode, document = INBOUND[name]
    path = data.draw(st.sampled_from(_number_leaves(document)), "number field")
    value = data.draw(st.booleans() | numeric_text, "replacement")
    with pytest.raises(CodecError) as refused:
        decode(raw(_replaced(document, path, value)))
    assert refused.value.reason == f"wrong_type:{path[0]}"


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_no_inbound_model_takes_a_number_or_string_for_a_bool(data: st.DataObject) -> None:
    name = data.draw(st.sampled_from([n for n, (_, _, doc) in INBOUND.items() if _bool_leaves(doc)]), "model")
    _, decode, document = INBOUND[name]
    path = data.draw(st.sampled_from(_bool_leaves(document)), "bool field")
    value = data.draw(
        st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.sampled_from(["true", "1", ""])
    )
    with pytest.raises(CodecError) as refused:
        decode(raw(_replaced(document, path, value)))
    assert refused.value.reason == f"wrong_type:{path[0]}"


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_an_empty_optional_string_is_not_given_in_every_inbound_model(data: st.DataObject) -> None:
    name = data.draw(st.sampled_from(sorted(INBOUND)), "model")
    model, decode, document = INBOUND[name]
    optional_text = [
        field
        for field, info in model.model_fields.items()
        if not info.is_required() and isinstance(document.get(field), str)
    ]
    field = data.draw(st.sampled_from(optional_text), "optional string")
    message, reference = decode(raw({**document, field: ""})), decode(raw(document))
    assert getattr(message, field) is None
    assert all(
        getattr(message, other) == getattr(reference, other) for other in model.model_fields if other != field
    )
