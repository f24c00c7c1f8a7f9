"""Operator commands over real Zenoh: the wire format, the daemon's queryables and the operator client.

A :class:`CommandServer` runs on a hermetic peer session listening on tcp/127.0.0.1:<free port>; a
fake loop (a thread that drains the command queue as the control loop does at each tick, and
answers from a tiny arm/disarm state machine) stands in for the daemon's loop; the client under
test is the one ``bodylink arm`` uses. After an intended change of the command messages,
regenerate the snapshot with ``BODYLINK_UPDATE_SNAPSHOTS=1 pytest tests/test_commands_zenoh.py``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from kit.realtime import free_port, wait_until
from kit.zenoh_loopback import hermetic_config, loopback_endpoint
from test_protocol_state import state_document

from apps.commands import cli as cli_commands
from apps.commands.client import client_zenoh_config, daemon_endpoints, read_state, send_command
from daemon.commands.queue import CommandQueue, CommandReply, CommandRequest
from daemon.commands.zenoh_server import CommandServer
from daemon.config.models import Config, ZenohConfig
from daemon.report.zenoh_security import ZenohSecurityConfig
from protocol.codec import MAX_PAYLOAD_BYTES
from protocol.commands import (
    CommandCodecError,
    CommandReplyMessage,
    CommandRequestMessage,
    decode_command_reply,
    decode_command_request,
    encode_command_reply,
    encode_command_request,
)
from protocol.keys import COMMANDS, Keys
from protocol.schemas import message_schemas
from protocol.state import StateMessage, encode_state

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # Zenoh sessions

zenoh = pytest.importorskip("zenoh")

SNAPSHOT = Path(__file__).parent / "snapshots" / "command_schemas.json"
MODES = ("joystick", "body", "dual")
CLIENT_TIMEOUT_S = 1.5


# --- the wire format ------------------------------------------------------------------------------


def test_request_and_reply_round_trip() -> None:
    request = CommandRequestMessage(argument="body")
    assert decode_command_request(encode_command_request(request)) == request
    reply = CommandReplyMessage(command="arm", accepted=False, status="disarmed", reason="body_stale")
    assert decode_command_reply(encode_command_reply(reply)) == reply
    assert json.loads(encode_command_reply(reply)) == {
        "schema_version": 1,
        "command": "arm",
        "accepted": False,
        "status": "disarmed",
        "reason": "body_stale",
    }


def test_an_empty_payload_is_a_request_without_argument() -> None:
    assert decode_command_request(b"") == CommandRequestMessage(argument=None)
    assert decode_command_request(b'{"schema_version": 1}').argument is None


@pytest.mark.parametrize(
    "payload",
    [
        b"not json",
        b"[]",
        b'{"schema_version": 2}',
        b'{"argument": "body", "force": true}',
        b'{"argument": 3}',
        b"\xff\xfe",
        b'{"argument": "' + b"x" * MAX_PAYLOAD_BYTES + b'"}',
    ],
    ids=["garbage", "array", "version", "extra", "number", "not_utf8", "oversized"],
)
def test_malformed_requests_raise_the_codec_error(payload: bytes) -> None:
    with pytest.raises(CommandCodecError):
        decode_command_request(payload)


def test_an_empty_argument_is_not_given() -> None:
    """Unity's JsonUtility writes "" for a string it never set: a stop button's request is a stop."""
    assert decode_command_request(b'{"schema_version": 1, "argument": ""}').argument is None


@given(st.binary(max_size=200))
def test_decoding_raises_nothing_but_the_codec_error(payload: bytes) -> None:
    for decode in (decode_command_request, decode_command_reply):
        with contextlib.suppress(CommandCodecError):
            decode(payload)


def test_command_schemas_match_the_snapshot() -> None:
    schemas = {
        "command_request": CommandRequestMessage.model_json_schema(),
        "command_reply": CommandReplyMessage.model_json_schema(),
    }
    rendered = json.dumps(schemas, indent=2, sort_keys=True) + "\n"
    if os.environ.get("BODYLINK_UPDATE_SNAPSHOTS") == "1":
        SNAPSHOT.write_text(rendered, encoding="utf-8")
    assert schemas == json.loads(SNAPSHOT.read_text(encoding="utf-8")), (
        "the command wire format changed: review it, bump schema_version if clients break, and "
        "regenerate tests/snapshots/command_schemas.json with BODYLINK_UPDATE_SNAPSHOTS=1"
    )
    listed = message_schemas("lab2/bodylink")
    assert listed["command_request"]["key"] == "lab2/bodylink/cmd/*"
    assert listed["command_reply"]["schema"] == schemas["command_reply"]


# --- a fake control loop --------------------------------------------------------------------------


class FakeLoop:
    """Drains the queue every millisecond, as the control loop does at each tick, and answers.

    The state machine is the daemon's in miniature: it starts disarmed, ``arm`` needs a fresh body,
    ``reattach`` needs to be armed, ``mode`` needs a known mode name.
    """

    def __init__(self, queue: CommandQueue, body_fresh: bool = True) -> None:
        self.queue = queue
        self.body_fresh = body_fresh
        self.status = "disarmed"
        self.mode = "dual"
        self.handled: list[CommandRequest] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-loop", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(0.001):
            for request in self.queue.drain():
                self.handled.append(request)
                request.answer(self._answer(request))

    def _answer(self, request: CommandRequest) -> CommandReply:
        if request.name == "arm":
            if not self.body_fresh:
                return CommandReply(False, self.status, "body_stale")
            self.status = "armed"
        elif request.name == "disarm":
            self.status = "disarmed"
        elif request.name == "stop":
            self.status = "stopping"
        elif request.name == "reattach" and self.status != "armed":
            return CommandReply(False, self.status, "not_armed")
        elif request.name == "mode":
            if request.argument not in MODES:
                return CommandReply(False, self.status, "unknown_mode")
            self.mode = request.argument
        return CommandReply(True, self.status)


@dataclass
class FakeDaemon:
    """The daemon's side of a test: its peer session, the command server and the fake loop."""

    session: Any
    server: CommandServer
    loop: FakeLoop | None
    queue: CommandQueue
    config: ZenohConfig  # what a client uses to reach it


def start_daemon(
    prefix: str, body_fresh: bool = True, with_loop: bool = True, reply_timeout_s: float = 1.0
) -> FakeDaemon:
    endpoint = loopback_endpoint()
    session = zenoh.open(hermetic_config(listen=[endpoint]))
    queue = CommandQueue()
    loop = FakeLoop(queue, body_fresh) if with_loop else None
    server = CommandServer(session, Keys(prefix), queue, reply_timeout_s=reply_timeout_s)
    return FakeDaemon(session, server, loop, queue, ZenohConfig(prefix=prefix, listen=(endpoint,)))


@pytest.fixture
def daemon_factory() -> Iterator[Any]:
    started: list[FakeDaemon] = []

    def factory(prefix: str = "bodylink", **options: Any) -> FakeDaemon:
        started.append(start_daemon(prefix, **options))
        return started[-1]

    yield factory
    for daemon in started:
        daemon.server.close()
        if daemon.loop is not None:
            daemon.loop.close()
        daemon.session.close()


def raw_query(daemon: FakeDaemon, key: str, payload: bytes) -> list[CommandReplyMessage]:
    """Every reply to a query with a raw payload (what a buggy or hostile client sends), decoded."""
    client = zenoh.open(client_zenoh_config(daemon.config))
    try:
        replies = list(client.get(key, payload=payload, timeout=CLIENT_TIMEOUT_S))
        assert all(reply.ok is not None for reply in replies)
        return [decode_command_reply(reply.ok.payload.to_bytes()) for reply in replies]
    finally:
        client.close()


# --- the server's callbacks, on a fake session ---------------------------------------------------


class FakePayload:
    """Like ``zenoh.ZBytes``: a length, and ``to_bytes`` (which may fail, as a corrupt one would)."""

    def __init__(self, data: bytes, broken: bool = False) -> None:
        self.data, self.broken = data, broken

    def __len__(self) -> int:
        return len(self.data)

    def to_bytes(self) -> bytes:
        if self.broken:
            raise RuntimeError("payload copy failed")
        return self.data


class FakeQuery:
    """Like ``zenoh.Query``: key, payload, ``reply`` (which may fail: the querier left) and ``drop``."""

    def __init__(self, key: str, payload: FakePayload | None, reply_fails: bool = False) -> None:
        self.key_expr, self.payload, self.reply_fails = key, payload, reply_fails
        self.replies: list[tuple[str, bytes]] = []
        self.dropped = False

    def reply(self, key: str, payload: bytes) -> None:
        if self.reply_fails:
            raise RuntimeError("querier gone")
        self.replies.append((key, payload))

    def drop(self) -> None:
        self.dropped = True


class FakeQueryable:
    def __init__(self) -> None:
        self.undeclared = False

    def undeclare(self) -> None:
        self.undeclared = True


class FakeSession:
    """Records ``declare_queryable`` calls; a test calls the callbacks as Zenoh's threads would."""

    def __init__(self) -> None:
        self.callbacks: dict[str, Any] = {}
        self.queryables: list[FakeQueryable] = []

    def declare_queryable(self, key: str, callback: Any) -> FakeQueryable:
        self.callbacks[key] = callback
        self.queryables.append(FakeQueryable())
        return self.queryables[-1]


def test_the_callbacks_never_raise_and_count_every_failure() -> None:
    session, queue = FakeSession(), CommandQueue()
    server = CommandServer(session, Keys(), queue, reply_timeout_s=0.5)
    key = Keys().command("arm")
    assert sorted(session.callbacks) == sorted(Keys().command(name) for name in COMMANDS)
    broken_payload = FakeQuery(key, FakePayload(b"{}", broken=True))
    session.callbacks[key](broken_payload)  # must not raise
    assert server.errors == 1 and broken_payload.dropped and broken_payload.replies == []
    gone = FakeQuery(key, FakePayload(b"not json"), reply_fails=True)
    session.callbacks[key](gone)  # the refusal cannot be sent either: counted, not raised
    assert (server.errors, server.bad_requests, server.answered) == (2, 1, 0) and gone.dropped
    assert queue.drain() == []
    late = FakeQuery(key, None, reply_fails=True)
    session.callbacks[key](late)  # submitted; its reply then fails on the replier thread
    [request] = queue.drain()
    request.answer(CommandReply(True, "armed"))
    wait_until(lambda: server.errors == 3, "the replier to count the failed reply", timeout_s=2.0)
    assert late.dropped
    ok = FakeQuery(key, FakePayload(b""))
    session.callbacks[key](ok)
    queue.drain()[0].answer(CommandReply(True, "armed"))
    wait_until(lambda: ok.dropped, "the reply", timeout_s=2.0)
    assert [(k, decode_command_reply(p).accepted) for k, p in ok.replies] == [(key, True)]
    server.close()
    server.close()  # idempotent
    assert all(queryable.undeclared for queryable in session.queryables)
    after = FakeQuery(key, FakePayload(b""))
    session.callbacks[key](after)  # a callback racing the undeclare: dropped, never queued
    assert after.dropped and after.replies == [] and queue.drain() == []


# --- the server and the client over Zenoh -------------------------------------------------------


def test_arm_is_accepted_through_the_loop(daemon_factory: Any) -> None:
    daemon = daemon_factory()
    reply = send_command(daemon.config, "arm", None, CLIENT_TIMEOUT_S)
    assert reply == CommandReplyMessage(command="arm", accepted=True, status="armed", reason=None)
    assert daemon.loop is not None and daemon.loop.status == "armed"
    [request] = daemon.loop.handled
    assert (request.name, request.argument, request.origin) == ("arm", None, "zenoh")
    # send_command returns on the first reply, maybe before the server's thread counted it.
    wait_until(lambda: daemon.server.answered == 1, "the answer to be counted")
    assert (daemon.server.bad_requests, daemon.server.errors) == (0, 0)


def test_a_refused_arm_carries_the_loops_reason(daemon_factory: Any) -> None:
    daemon = daemon_factory(body_fresh=False)
    reply = send_command(daemon.config, "arm", None, CLIENT_TIMEOUT_S)
    assert reply == CommandReplyMessage(command="arm", accepted=False, status="disarmed", reason="body_stale")


def test_mode_carries_its_argument_under_any_prefix(daemon_factory: Any) -> None:
    daemon = daemon_factory("lab2/bodylink")
    reply = send_command(daemon.config, "mode", "body", CLIENT_TIMEOUT_S)
    assert reply is not None and reply.accepted and reply.command == "mode"
    assert daemon.loop is not None and daemon.loop.mode == "body"
    assert daemon.loop.handled[0].argument == "body"
    # The same daemon under another prefix is not reached.
    other = daemon.config.model_copy(update={"prefix": "bodylink"})
    assert send_command(other, "mode", "joystick", CLIENT_TIMEOUT_S) is None
    assert daemon.loop.mode == "body"


def test_commands_are_answered_in_order(daemon_factory: Any) -> None:
    daemon = daemon_factory()
    sequence = [("reattach", None), ("arm", None), ("reattach", None), ("stop", None), ("disarm", None)]
    replies = [send_command(daemon.config, name, argument, CLIENT_TIMEOUT_S) for name, argument in sequence]
    assert [(r.command, r.accepted, r.status) for r in replies if r is not None] == [
        ("reattach", False, "disarmed"),
        ("arm", True, "armed"),
        ("reattach", True, "armed"),
        ("stop", True, "stopping"),
        ("disarm", True, "disarmed"),
    ]


@pytest.mark.parametrize(
    "payload",
    [b"not json", b'{"argument": "body", "force": true}', b"x" * (MAX_PAYLOAD_BYTES + 1)],
    ids=["garbage", "extra_field", "oversized"],
)
def test_a_bad_payload_is_refused_and_counted_without_reaching_the_loop(
    daemon_factory: Any, payload: bytes
) -> None:
    daemon = daemon_factory()
    key = Keys().command("arm")
    assert raw_query(daemon, key, payload) == [
        CommandReplyMessage(command="arm", accepted=False, status="unknown", reason="bad_request")
    ]
    assert (daemon.server.bad_requests, daemon.server.answered) == (1, 1)
    assert daemon.loop is not None and daemon.loop.handled == [] and daemon.loop.status == "disarmed"


def test_an_empty_payload_is_a_command_without_argument(daemon_factory: Any) -> None:
    daemon = daemon_factory()
    [reply] = raw_query(daemon, Keys().command("stop"), b"")
    assert reply.accepted and reply.status == "stopping"


def test_a_wildcard_query_triggers_no_command(daemon_factory: Any) -> None:
    """``<prefix>/cmd/*`` reaches every queryable: arm, stop, disarm at once must not happen."""
    daemon = daemon_factory()
    replies = raw_query(daemon, "bodylink/cmd/*", b"")
    assert sorted(r.command for r in replies) == sorted(COMMANDS)
    assert all(r.reason == "bad_request" and not r.accepted for r in replies)
    assert daemon.loop is not None and daemon.loop.handled == []


def test_a_silent_loop_is_answered_no_reply_from_loop(daemon_factory: Any) -> None:
    daemon = daemon_factory(with_loop=False, reply_timeout_s=0.2)
    started_s = time.monotonic()
    reply = send_command(daemon.config, "arm", None, CLIENT_TIMEOUT_S)
    elapsed_s = time.monotonic() - started_s
    assert reply == CommandReplyMessage(
        command="arm", accepted=False, status="unknown", reason="no_reply_from_loop"
    )
    assert 0.2 <= elapsed_s < 1.0
    assert [r.name for r in daemon.queue.drain()] == ["arm"]  # it was submitted, never answered


def test_no_daemon_is_none_fast() -> None:
    nobody = ZenohConfig(listen=(loopback_endpoint(),))
    started_s = time.monotonic()
    assert send_command(nobody, "arm", None, CLIENT_TIMEOUT_S) is None
    assert read_state(nobody, CLIENT_TIMEOUT_S) is None
    assert time.monotonic() - started_s < 0.5


def test_read_state_returns_the_next_published_state(daemon_factory: Any) -> None:
    daemon = daemon_factory()
    message = StateMessage.model_validate(state_document(status="armed", reasons=["body_stale"]))
    stop = threading.Event()

    def publish() -> None:  # the daemon publishes every tick; a garbage sample must be skipped
        publisher = daemon.session.declare_publisher(Keys().state)
        while not stop.wait(0.01):
            publisher.put(b"garbage")
            publisher.put(encode_state(message))
        publisher.undeclare()

    thread = threading.Thread(target=publish)
    thread.start()
    try:
        assert read_state(daemon.config, CLIENT_TIMEOUT_S) == message
    finally:
        stop.set()
        thread.join()


# --- the operator command line ---------------------------------------------------------------------


def cli(daemon_config: ZenohConfig, *argv: str) -> int:
    """``bodylink <argv>`` through the sub-commands' own parser, against the daemon at ``daemon_config``."""
    parser = argparse.ArgumentParser(prog="bodylink")
    cli_commands.add_parsers(parser.add_subparsers(dest="command", required=True))
    return cli_commands.run(Config(zenoh=daemon_config), parser.parse_args(list(argv)))


def test_cli_prints_one_line_and_exits_by_acceptance(daemon_factory: Any, capsys: Any) -> None:
    daemon = daemon_factory()
    assert cli(daemon.config, "reattach", "--timeout", "1") == 1
    assert capsys.readouterr().out == "refused: not_armed (status disarmed)\n"
    assert cli(daemon.config, "arm") == 0
    assert capsys.readouterr().out == "armed\n"
    assert cli(daemon.config, "mode", "joystick") == 0
    assert capsys.readouterr().out == "mode joystick (status armed)\n"
    assert daemon.loop is not None and daemon.loop.mode == "joystick"


def test_cli_names_the_key_and_endpoints_when_no_daemon_answers(capsys: Any) -> None:
    port = free_port()
    nobody = ZenohConfig(
        prefix="lab2/bodylink",
        listen=(f"tcp/0.0.0.0:{port}",),
        security=ZenohSecurityConfig(allow_unauthenticated_network=True),
    )
    assert daemon_endpoints(nobody) == (f"tcp/127.0.0.1:{port}",)  # a daemon on every interface
    assert cli(nobody, "stop", "--timeout", "0.5") == 1
    error = capsys.readouterr().err
    assert "no daemon answered on lab2/bodylink/cmd/stop" in error and f"tcp/127.0.0.1:{port}" in error
    assert cli(nobody, "status", "--timeout", "0.5") == 1
    assert "lab2/bodylink/state" in capsys.readouterr().err


def test_cli_status_prints_status_mode_and_reasons(daemon_factory: Any, capsys: Any) -> None:
    daemon = daemon_factory()
    message = StateMessage.model_validate(
        state_document(status="armed", reasons=["cartesian_speed_capped"], stop_reason=None)
    )
    stop = threading.Event()

    def publish() -> None:
        publisher = daemon.session.declare_publisher(Keys().state)
        while not stop.wait(0.01):
            publisher.put(encode_state(message))
        publisher.undeclare()

    thread = threading.Thread(target=publish)
    thread.start()
    try:
        assert cli(daemon.config, "status") == 0
    finally:
        stop.set()
        thread.join()
    assert capsys.readouterr().out == f"armed (mode {message.mode}): cartesian_speed_capped\n"


def test_cli_refuses_an_unknown_mode_and_a_config_without_zenoh(capsys: Any) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli(ZenohConfig(), "mode", "telepathy")
    assert exit_info.value.code == 2
    assert cli(ZenohConfig(enabled=False), "arm") == 1
    assert "zenoh.enabled is false" in capsys.readouterr().err
