"""Bridge mode: the sample codec, the daemon-side sources, the forwarder, and a bridge process end to end.

The end-to-end test is the real use: a fake Motive (in this process) -> ``python -m apps.bridge
body`` (its own process, the NatNet adapter) -> Zenoh over tcp/127.0.0.1 -> the daemon-side
``zenoh`` body source (this process, on a session of the test). Peer mode, no scouting; network
waits poll with a short bounded timeout.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import socket
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from kit.realtime import free_port, wait_until
from kit.safety_helpers import SettableBodySource, SettableJoystickSource
from numpy.testing import assert_allclose
from pydantic import ValidationError

from adapters.base import AdapterInitError, BodyPoseSource, JoystickSample, JoystickSource, PoseSample
from adapters.bridge.config import ZenohBodyInputConfig, ZenohJoystickInputConfig
from adapters.bridge.subscriber import (
    BridgedBodySource,
    BridgedJoystickSource,
    create_body_source,
    create_joystick_source,
)
from adapters.natnet.fake_motive import FakeMotiveServer, FakeRigidBody
from adapters.natnet.packets import MessageId
from adapters.registry import AdapterContext
from apps.bridge.publisher import (
    EXIT_CONFIG,
    EXIT_FAILURE,
    SampleForwarder,
    run_at_rate,
    run_bridge,
)
from daemon.clock import SimulatedClock
from daemon.config.models import Config, ZenohConfig
from daemon.report.zenoh_session import open_session
from protocol.codec import MAX_PAYLOAD_BYTES
from protocol.keys import Keys
from protocol.samples import (
    BodySampleMessage,
    JoystickSampleMessage,
    SampleCodecError,
    decode_body_sample,
    decode_joystick_sample,
    encode_sample,
)

pytestmark = pytest.mark.slow  # Zenoh sessions and a bridge process

TIMEOUT_S = 8.0
PREFIX = "bridgetest"


def newest_is(source: BridgedBodySource, predicate: Callable[[PoseSample], bool]) -> Callable[[], bool]:
    """A condition: the source's newest sample exists and satisfies ``predicate``."""

    def check() -> bool:
        sample = source.latest(0.0)
        return sample is not None and predicate(sample)

    return check


def sender_stamp_is(t_sender_s: float) -> Callable[[PoseSample], bool]:
    return lambda sample: sample.device_time_s == t_sender_s


def body_payload(**overrides: Any) -> dict[str, Any]:
    message: dict[str, Any] = {
        "schema_version": 1,
        "t_sender_s": 12.5,
        "frame_number": 7,
        "position_in_world": [0.9, -0.1, 1.3],
        "quat_xyzw": [0.0, 0.0, 0.0, 1.0],
        "health": None,
    }
    message.update(overrides)
    return message


def joystick_payload(**overrides: Any) -> dict[str, Any]:
    message: dict[str, Any] = {
        "schema_version": 1,
        "t_sender_s": 3.25,
        "deflection": [0.5, -0.25, 0.0],
        "buttons": [True, False],
    }
    message.update(overrides)
    return message


def raw(message: dict[str, Any]) -> bytes:
    return json.dumps(message).encode()


@pytest.fixture
def clock() -> SimulatedClock:
    """The daemon clock, moved by hand: receive stamps are exact and staleness is deterministic."""
    return SimulatedClock()


# -- the codec ---------------------------------------------------------------------------------


def test_messages_round_trip() -> None:
    body = BodySampleMessage(
        t_sender_s=1.5, frame_number=3, position_in_world=(1.0, 2.0, 3.0), quat_xyzw=(0.0, 0.6, 0.0, 0.8)
    )
    assert decode_body_sample(encode_sample(body)) == body
    joystick = JoystickSampleMessage(t_sender_s=2.0, deflection=(0.1, 0.0, -1.0), buttons=(False, True))
    assert decode_joystick_sample(encode_sample(joystick)) == joystick
    assert decode_body_sample(raw(body_payload(health="occluded"))).health == "occluded"
    # "" is "not given" (a Unity sender cannot write null), as for every optional string.
    assert decode_joystick_sample(raw(joystick_payload(health=""))).health is None


@pytest.mark.parametrize(
    "overrides",
    [
        {"schema_version": 2},
        {"position_in_world": [0.0, 0.0]},
        {"position_in_world": [0.0, 0.0, 1001.0]},  # beyond any lab
        {"position_in_world": ["0.1", 0.0, 0.0]},  # strict: a string is not a number
        {"quat_xyzw": [0.0, 0.0, 0.0, 2.0]},  # not a rotation
        {"frame_number": -1},
        {"health": "two words"},
        {"health": "x" * 65},
        {"t_sender_s": None},
        {"extra": 1},
    ],
)
def test_body_codec_rejects(overrides: dict[str, Any]) -> None:
    with pytest.raises(SampleCodecError):
        decode_body_sample(raw(body_payload(**overrides)))


@pytest.mark.parametrize(
    "payload",
    [
        raw(joystick_payload(deflection=[0.0, 1.6, 0.0])),
        raw(joystick_payload(buttons=[1, 0])),  # strict: 1 is not true
        raw(joystick_payload(buttons=[False] * 65)),
        raw(joystick_payload(deflection=[0.0, True, 0.0])),  # strict: true is not a number
        b'{"schema_version": 1, "t_sender_s": 1.0, "deflection": [NaN, 0, 0]}',
        b'{"schema_version": 1, "t_sender_s": 1e999, "deflection": [0, 0, 0]}',
        b"\xff\xfe not utf-8",
        b"",
    ],
)
def test_joystick_codec_rejects(payload: bytes) -> None:
    with pytest.raises(SampleCodecError):
        decode_joystick_sample(payload)


def test_oversized_payload_is_rejected_before_parsing() -> None:
    padded = raw(body_payload()) + b" " * MAX_PAYLOAD_BYTES
    with pytest.raises(SampleCodecError, match="exceeds"):
        decode_body_sample(padded)


@given(st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode)))
def test_decoders_raise_only_the_codec_error(payload: bytes) -> None:
    for decode in (decode_body_sample, decode_joystick_sample):
        with contextlib.suppress(SampleCodecError):
            decode(payload)


# -- config ------------------------------------------------------------------------------------


def test_config_defaults_and_rejects() -> None:
    assert ZenohBodyInputConfig().name == "default" and ZenohJoystickInputConfig().kind == "zenoh"
    for bad in ({"name": "a/b"}, {"name": "*"}, {"name": ""}, {"stale_after_s": 0.0}, {"rate_hz": 1}):
        with pytest.raises(ValidationError):
            ZenohBodyInputConfig.model_validate(bad)
    with pytest.raises(ValidationError):
        ZenohJoystickInputConfig.model_validate({"stale_after_s": math.nan})


# -- the daemon-side sources, without network --------------------------------------------------


@pytest.mark.parametrize("t_sender_s", [-1e9, 0.0, 1e9])
def test_body_sample_is_stamped_on_receipt(clock: SimulatedClock, t_sender_s: float) -> None:
    source = create_body_source(ZenohBodyInputConfig(), AdapterContext(now_s=clock.now))
    assert source.health(clock.now()) == "no_bridge" and source.latest(clock.now()) is None
    clock.advance_to(50.0)
    assert source.handle_payload(raw(body_payload(t_sender_s=t_sender_s)), clock.now())
    sample = source.latest(clock.now())
    assert sample is not None
    assert sample.receive_time_s == 50.0  # the sender's clock changes nothing ...
    assert sample.device_time_s == t_sender_s  # ... it travels on for latency figures only
    assert sample.frame_number == 7
    assert_allclose(sample.position_in_world, [0.9, -0.1, 1.3])
    assert source.health(50.0) is None
    assert source.health(50.0 + 0.26) == "stale"


def test_body_health_forwards_the_bridge_and_bad_payloads_are_counted(clock: SimulatedClock) -> None:
    source = BridgedBodySource(ZenohBodyInputConfig(stale_after_s=1.0), AdapterContext(now_s=clock.now))
    assert source.handle_payload(raw(body_payload(health="bright_light")), clock.now())
    assert source.health(clock.now()) == "bright_light"
    assert source.handle_payload(raw(body_payload()), clock.now())
    good = source.latest(clock.now())
    for bad in (b"{", raw(body_payload(quat_xyzw=[0.0, 0.0, 0.0, 0.0])), b"[]"):
        assert not source.handle_payload(bad, clock.now())
    assert (source.received, source.dropped) == (2, 3)
    assert good is not None and source.latest(clock.now()) is good  # the last good sample stays


def test_a_flagged_body_sample_is_never_handed_out(clock: SimulatedClock) -> None:
    """Only a sample that came without a health reason is a body sample: however the daemon's reads
    of latest() and health() interleave with arrivals, a flagged one never reaches the guard."""
    source = BridgedBodySource(ZenohBodyInputConfig(stale_after_s=1.0), AdapterContext(now_s=clock.now))
    assert source.handle_payload(raw(body_payload(health="occluded")), clock.now())
    assert source.health(clock.now()) == "occluded" and source.latest(clock.now()) is None
    clock.advance_to(1.0)
    assert source.handle_payload(raw(body_payload(frame_number=8)), clock.now())
    healthy = source.latest(clock.now())
    assert healthy is not None and healthy.frame_number == 8 and source.health(clock.now()) is None
    clock.advance_to(1.1)
    assert source.handle_payload(raw(body_payload(frame_number=9, health="occluded")), clock.now())
    assert source.latest(clock.now()) is healthy, "the flagged frame 9 is not handed out"
    assert source.health(clock.now()) == "occluded"


def test_body_quaternion_is_normalised(clock: SimulatedClock) -> None:
    source = BridgedBodySource(ZenohBodyInputConfig(), AdapterContext(now_s=clock.now))
    source.handle_payload(raw(body_payload(quat_xyzw=[0.0, 0.0, 0.0, 1.005])), clock.now())
    sample = source.latest(clock.now())
    assert sample is not None
    assert_allclose(sample.quat_xyzw, [0.0, 0.0, 0.0, 1.0], atol=1e-15)


def test_joystick_silence_at_rest_is_not_a_fault(clock: SimulatedClock) -> None:
    context = AdapterContext(now_s=clock.now)
    source = create_joystick_source(ZenohJoystickInputConfig(stale_after_s=0.1), context)
    assert source.health(clock.now()) == "no_bridge"
    source.handle_payload(raw(joystick_payload(t_sender_s=-5e8)), clock.now())
    sample = source.latest(clock.now())
    assert sample is not None and sample.receive_time_s == clock.now()
    assert_allclose(sample.deflection, [0.5, -0.25, 0.0])
    assert sample.buttons == (True, False)
    assert source.health(clock.now() + 0.05) is None
    assert source.health(clock.now() + 0.15) == "stuck"  # a non-zero value no longer refreshed
    source.handle_payload(raw(joystick_payload(deflection=[0.0, 0.0, 0.0])), clock.now())
    assert source.health(clock.now() + 60.0) is None  # at rest, silent
    source.handle_payload(raw(joystick_payload(health="unplugged")), clock.now())
    assert source.health(clock.now()) == "unplugged"


def test_sources_satisfy_the_seams_and_need_a_session(clock: SimulatedClock) -> None:
    body = create_body_source(ZenohBodyInputConfig(), AdapterContext(now_s=clock.now))
    joystick = create_joystick_source(ZenohJoystickInputConfig(name="left"), AdapterContext(now_s=clock.now))
    assert isinstance(body, BodyPoseSource) and isinstance(joystick, JoystickSource)
    assert joystick.key == Keys("bodylink").bridged_input("joystick", "left")
    with pytest.raises(AdapterInitError, match=r"zenoh\.enabled"):
        body.open()
    with pytest.raises(AdapterInitError):
        create_body_source(ZenohJoystickInputConfig(), AdapterContext(now_s=clock.now))  # type: ignore[arg-type]


# -- the bridge side, without network ----------------------------------------------------------


def pose(receive_time_s: float, x: float = 0.5) -> PoseSample:
    return PoseSample(np.array([x, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]), receive_time_s, 9.0, 42)


def test_forwarder_publishes_each_new_sample_once() -> None:
    source, sent = SettableBodySource(), list[bytes]()
    forwarder = SampleForwarder("body", source, sent.append)
    assert not forwarder.poll(0.0)  # nothing yet
    source.sample = pose(1.0)
    source.health_text = "recording mode"  # not a token: made one
    assert forwarder.poll(1.0)
    assert not forwarder.poll(1.1) and not forwarder.poll(1.2)  # the same sample is not repeated
    source.sample = pose(1.3, x=0.6)
    assert forwarder.poll(1.3)
    first, second = (decode_body_sample(payload) for payload in sent)
    assert (first.t_sender_s, first.frame_number, first.health) == (1.0, 42, "recording_mode")
    assert second.position_in_world == (0.6, 0.0, 1.0)
    assert forwarder.published == 2


def test_forwarder_sends_a_button_change_with_the_old_stamp_and_a_new_problem_once() -> None:
    """A SpaceMouse after a full kernel queue hands out a new button state with its last trusted
    stamp: the stop button must get through. A new problem report goes out with the last sample
    (flagged: the daemon never uses it); a report that clears never re-sends an old sample."""
    source, sent = SettableJoystickSource(), list[bytes]()
    forwarder = SampleForwarder("joystick", source, sent.append)
    source.sample = JoystickSample(np.zeros(3), (False, False), 4.0)
    assert forwarder.poll(4.0)
    source.sample = JoystickSample(np.zeros(3), (False, True), 4.0)  # the stop, same stamp
    assert forwarder.poll(4.1)
    assert not forwarder.poll(4.2)
    source.health_text = "never_spoke"
    assert forwarder.poll(4.3) and not forwarder.poll(4.4), "the new problem once"
    source.health_text = None
    assert not forwarder.poll(4.5), "a cleared problem re-sends nothing"
    messages = [decode_joystick_sample(payload) for payload in sent]
    assert [(m.buttons, m.health) for m in messages] == [
        ((False, False), None),
        ((False, True), None),
        ((False, True), "never_spoke"),
    ]


def test_forwarder_drops_unpublishable_samples() -> None:
    source, sent = SettableBodySource(), list[bytes]()
    forwarder = SampleForwarder("body", source, sent.append)
    source.sample = PoseSample(np.array([math.nan, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]), 2.0)
    assert not forwarder.poll(2.0) and not forwarder.poll(2.1)
    assert (forwarder.invalid, sent) == (1, [])  # counted once, not retried every tick


def test_forwarder_joystick_message() -> None:
    source, sent = SettableJoystickSource(), list[bytes]()
    forwarder = SampleForwarder("joystick", source, sent.append)
    numpy_buttons: Any = tuple(np.array([True, False]))  # as a device might hand them out
    source.sample = JoystickSample(np.array([0.25, 0.0, -1.0]), numpy_buttons, 4.0)
    assert forwarder.poll(4.0)
    message = decode_joystick_sample(sent[0])
    assert message.deflection == (0.25, 0.0, -1.0)
    assert (message.buttons, message.t_sender_s) == ((True, False), 4.0)


def test_run_at_rate_keeps_an_absolute_grid() -> None:
    now = [0.0]
    ticks: list[float] = []

    def step(now_s: float) -> None:
        ticks.append(now_s)
        now[0] += 0.35 if len(ticks) == 3 else 0.01  # the tick at 0.2 s ends at 0.55 s

    def sleep(seconds: float) -> None:
        now[0] += seconds

    skipped = run_at_rate(10.0, lambda: len(ticks) >= 6, step, clock=lambda: now[0], sleep=sleep)
    assert skipped == 2  # the 0.3 s and 0.4 s ticks; the 0.5 s one runs late, then the grid holds
    assert_allclose(ticks, [0.0, 0.1, 0.2, 0.55, 0.6, 0.7], atol=1e-9)


@pytest.mark.parametrize(
    ("slot", "name", "rate_hz", "inputs", "zenoh_enabled"),
    [
        ("head", "default", 100.0, None, True),  # no such slot
        ("body", "default", 100.0, None, True),  # simulated: lives in the daemon
        ("body", "default", 100.0, ZenohBodyInputConfig(), True),  # would republish itself
        ("body", "default", 100.0, {"kind": "natnet", "rigid_body_id": 1}, False),  # no Zenoh
        ("body", "a/b", 100.0, {"kind": "natnet", "rigid_body_id": 1}, True),
        ("body", "default", 0.0, {"kind": "natnet", "rigid_body_id": 1}, True),
        ("body", "default", math.inf, {"kind": "natnet", "rigid_body_id": 1}, True),
    ],
)
def test_run_bridge_refuses_bad_setups_before_opening_anything(
    slot: str, name: str, rate_hz: float, inputs: Any, zenoh_enabled: bool
) -> None:
    settings: dict[str, Any] = {"zenoh": {"enabled": zenoh_enabled}}
    if isinstance(inputs, dict):
        settings["inputs"] = {"body": inputs}
    config = Config.model_validate(settings)
    if isinstance(inputs, ZenohBodyInputConfig):  # not in the config union yet: put in place unvalidated
        config = config.model_copy(update={"inputs": config.inputs.model_copy(update={"body": inputs})})
    assert run_bridge(config, slot, name, rate_hz, stop=lambda: True) == EXIT_CONFIG


@pytest.mark.realtime  # a socket held open
def test_run_bridge_fails_cleanly_when_zenoh_cannot_listen() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        config = Config.model_validate(
            {"zenoh": {"listen": [endpoint]}, "inputs": {"body": {"kind": "natnet", "rigid_body_id": 1}}}
        )
        assert run_bridge(config, "body", "default", 100.0, stop=lambda: True) == EXIT_FAILURE


# -- over Zenoh --------------------------------------------------------------------------------


@pytest.fixture
def daemon_session() -> Iterator[tuple[Any, int]]:
    """The daemon's session: listens on a free loopback port, as the daemon's default config does."""
    pytest.importorskip("zenoh")
    port = free_port()
    session = open_session(ZenohConfig(prefix=PREFIX, listen=(f"tcp/127.0.0.1:{port}",)))
    yield session, port
    session.close()


@pytest.mark.realtime  # a Zenoh session, waits in wall time
def test_joystick_samples_over_zenoh(daemon_session: tuple[Any, int], clock: SimulatedClock) -> None:
    import zenoh

    session, port = daemon_session
    source = BridgedJoystickSource(
        ZenohJoystickInputConfig(name="desk"),
        AdapterContext(now_s=clock.now, key_prefix=PREFIX, zenoh_session=lambda: session),
    )
    source.open()
    bridge_session = open_session(ZenohConfig(prefix=PREFIX, listen=(), connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        publisher = bridge_session.declare_publisher(
            source.key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME
        )
        device = SettableJoystickSource()
        forwarder = SampleForwarder("joystick", device, publisher.put)
        stamp = [0.0]

        def deflect() -> None:  # a new reading each round, until the sessions have met
            stamp[0] += 0.001
            device.sample = JoystickSample(np.array([0.0, 0.75, 0.0]), (True,), stamp[0])
            forwarder.poll(stamp[0])

        clock.advance_to(321.0)
        wait_until(lambda: source.received > 0, "a joystick sample", TIMEOUT_S, action=deflect)
        sample = source.latest(clock.now())
        assert sample is not None and sample.receive_time_s == 321.0 and sample.buttons == (True,)
        assert_allclose(sample.deflection, [0.0, 0.75, 0.0])
    finally:
        source.close()
        bridge_session.close()


THORAX = FakeRigidBody(1, "thorax", (0.25, 1.5, -0.75), (0.0, 0.5, 0.0, 0.8660253882408142))


def z_up(body: FakeRigidBody) -> tuple[np.ndarray, np.ndarray]:
    """Motive's Y-up pose in the Z-up world (identity registration): (x, -z, y)."""
    x, y, z = body.position_m
    qx, qy, qz, qw = body.quat_xyzw
    return np.array([x, -z, y]), np.array([qx, -qz, qy, qw]) / math.sqrt(qx**2 + qy**2 + qz**2 + qw**2)


@pytest.mark.realtime  # a bridge process over Zenoh
def test_natnet_bridge_process_to_daemon(
    daemon_session: tuple[Any, int], clock: SimulatedClock, tmp_path: Path
) -> None:
    session, port = daemon_session
    motive = FakeMotiveServer().start()
    motive.set_body(THORAX)
    source = create_body_source(
        ZenohBodyInputConfig(name="motive"),
        AdapterContext(now_s=clock.now, key_prefix=PREFIX, zenoh_session=lambda: session),
    )
    source.open()
    bridge_config = {
        "zenoh": {"prefix": PREFIX, "mode": "peer", "listen": [], "connect": [f"tcp/127.0.0.1:{port}"]},
        "inputs": {
            "body": {"kind": "natnet", "command_port": motive.command_port, "rigid_body_name": "thorax"}
        },
    }
    config_path = tmp_path / "bridge.yaml"
    config_path.write_text(yaml.safe_dump(bridge_config), encoding="utf-8")
    bridge = subprocess.Popen(
        [sys.executable, "-m", "apps.bridge", "body", "--config", str(config_path), "--name", "motive"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Something else on the key, while the bridge starts: malformed messages are dropped and
        # counted; a valid one stamped by a clock far in the past or future is stamped on receipt.
        for bad in (b"garbage", raw(body_payload(position_in_world=[0.0, 0.0, math.inf])), b"{}"):
            session.put(source.key, bad)
        wait_until(lambda: source.dropped == 3, "3 dropped messages", TIMEOUT_S)
        for t_sender_s in (-1e9, 1e9):
            clock.advance_to(150.0 + t_sender_s / 1e9)
            session.put(source.key, raw(body_payload(t_sender_s=t_sender_s, frame_number=None)))
            wait_until(newest_is(source, sender_stamp_is(t_sender_s)), "the stamped message", TIMEOUT_S)
            sample = source.latest(clock.now())
            assert sample is not None and sample.receive_time_s == clock.now()
            assert source.health(clock.now()) is None  # not stale: its age is the daemon's own

        # Motive -> bridge -> Zenoh -> daemon.
        clock.advance_to(200.0)
        motive.start_streaming(250.0)
        wait_until(
            newest_is(source, lambda s: s.frame_number is not None), "a frame", TIMEOUT_S, process=bridge
        )
        sample = source.latest(clock.now())
        assert sample is not None
        position, quat = z_up(THORAX)
        assert_allclose(sample.position_in_world, position, atol=1e-7)
        assert_allclose(sample.quat_xyzw, quat, atol=1e-7)
        assert sample.receive_time_s == 200.0 and source.health(clock.now()) is None

        moved = motive.update_body(1, position_m=(-0.5, 1.25, 0.5))
        clock.advance_to(201.0)
        wait_until(
            newest_is(source, lambda s: abs(s.position_in_world[0] + 0.5) < 1e-6),
            "the moved body",
            TIMEOUT_S,
            process=bridge,
        )
        sample = source.latest(clock.now())
        assert sample is not None and sample.receive_time_s == 201.0
        assert_allclose(sample.position_in_world, z_up(moved)[0], atol=1e-7)
        assert source.dropped == 3  # the bridge's own messages are all valid

        motive.stop_streaming()
        bridge.send_signal(signal.SIGTERM)
        out, err = bridge.communicate(timeout=5.0)
        assert bridge.returncode == 0, err
        assert "published" in out
        assert motive.wait_for_requests(MessageId.DISCONNECT)  # the bridge closed its adapter
        assert source.health(clock.now() + 1.0) == "stale"
    finally:
        if bridge.poll() is None:
            bridge.kill()
            bridge.communicate()
        source.close()
        motive.stop()
