"""Operator commands over Zenoh: one queryable per command key, answered by the control loop.

A query on ``<prefix>/cmd/<name>`` is decoded on the Zenoh thread and submitted to the
:class:`~daemon.commands.queue.CommandQueue` (origin ``zenoh``); the loop answers it at its next
tick and the reply goes back on the query. Waiting for the loop happens on one replier thread of
this server, never on the Zenoh thread: a Zenoh callback that blocks stalls the session's other
traffic (the headset pose arrives on the same session). Nothing here decides whether a command is
allowed: the loop does, this only carries requests and replies.
"""

from __future__ import annotations

import contextlib
import queue as queue_module
import threading
import time
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from daemon.commands.queue import CommandQueue, CommandReply, CommandRequest
from protocol.codec import MAX_PAYLOAD_BYTES
from protocol.commands import (
    CommandCodecError,
    CommandReplyMessage,
    decode_command_request,
    encode_command_reply,
)
from protocol.keys import COMMANDS, Keys

ORIGIN = "zenoh"
UNKNOWN_STATUS = "unknown"
"""The status sent when the loop was not asked (bad request) or did not answer: the server cannot know it."""


@dataclass(frozen=True, slots=True)
class _Waiting:
    """A submitted command whose query still waits for the loop's reply."""

    query: Any
    reply_key: str
    request: CommandRequest
    deadline_s: float  # time.monotonic() after which the loop is deemed not to answer [s]


class CommandServer:
    """Serves the operator commands of :data:`protocol.keys.COMMANDS` on an open Zenoh session.

    Args:
        session: the daemon's open ``zenoh.Session`` (the server does not close it).
        keys: the key expressions (their prefix).
        queue: the command queue the control loop drains.
        reply_timeout_s: how long a query waits for the loop's reply (wall time) [s]; without one it
            is answered ``accepted=false``, reason ``no_reply_from_loop``.

    Attributes:
        answered: queries answered, whatever the answer.
        bad_requests: queries refused with ``bad_request`` (undecodable, oversized or wildcard).
        errors: exceptions caught in a callback or the replier (the query then gets no reply).
    """

    def __init__(self, session: Any, keys: Keys, queue: CommandQueue, reply_timeout_s: float = 1.0) -> None:
        if not reply_timeout_s > 0.0:
            raise ValueError(f"reply_timeout_s must be > 0, got {reply_timeout_s}")
        self._queue = queue
        self._reply_timeout_s = reply_timeout_s
        self._counter_lock = threading.Lock()
        self._counts = {"answered": 0, "bad_requests": 0, "errors": 0}
        self._closed = False
        self._waiting: queue_module.Queue[_Waiting | None] = queue_module.Queue()
        self._replier = threading.Thread(
            target=self._reply_loop, name="bodylink-command-replier", daemon=True
        )
        self._replier.start()
        self._queryables: list[Any] = []
        try:
            for name in COMMANDS:
                key = keys.command(name)
                self._queryables.append(session.declare_queryable(key, self._callback(name, key)))
        except Exception:
            self.close()
            raise

    @property
    def answered(self) -> int:
        with self._counter_lock:
            return self._counts["answered"]

    @property
    def bad_requests(self) -> int:
        with self._counter_lock:
            return self._counts["bad_requests"]

    @property
    def errors(self) -> int:
        with self._counter_lock:
            return self._counts["errors"]

    def close(self) -> None:
        """Undeclare the queryables and stop the replier (queries already submitted are answered first)."""
        if self._closed:
            return
        self._closed = True
        for queryable in self._queryables:
            with contextlib.suppress(Exception):  # the session may already be closed
                queryable.undeclare()
        self._queryables.clear()
        self._waiting.put(None)
        self._replier.join(timeout=self._reply_timeout_s + 1.0)

    def __enter__(self) -> CommandServer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _callback(self, name: str, key: str) -> Any:
        def on_query(query: Any) -> None:  # runs on a Zenoh thread: must not block, must not raise
            try:
                self._on_query(name, key, query)
            except Exception:
                self._count("errors")
                with contextlib.suppress(Exception):
                    query.drop()

        return on_query

    def _on_query(self, name: str, key: str, query: Any) -> None:
        if self._closed:
            query.drop()  # shutting down: the client sees no reply, as if the daemon were gone
            return
        # A query on a wildcard (``<prefix>/cmd/*``) reaches every command's queryable: it would arm,
        # stop and disarm at once. Only a query on exactly one command key is a command.
        if str(query.key_expr) != key:
            self._refuse(query, key, name)
            return
        zbytes = query.payload
        if zbytes is not None and len(zbytes) > MAX_PAYLOAD_BYTES:  # before copying it out of Zenoh
            self._refuse(query, key, name)
            return
        try:
            message = decode_command_request(b"" if zbytes is None else zbytes.to_bytes())
        except CommandCodecError:
            self._refuse(query, key, name)
            return
        request = self._queue.submit(name, message.argument, origin=ORIGIN)
        self._waiting.put(_Waiting(query, key, request, time.monotonic() + self._reply_timeout_s))

    def _refuse(self, query: Any, key: str, name: str) -> None:
        self._count("bad_requests")
        refusal = CommandReplyMessage(
            command=name, accepted=False, status=UNKNOWN_STATUS, reason="bad_request"
        )
        self._send(query, key, refusal)

    def _reply_loop(self) -> None:
        # The loop answers in FIFO order, so waiting for each request in turn delays none: a later
        # request answered early is sent as soon as the earlier ones are.
        while (waiting := self._waiting.get()) is not None:
            try:
                remaining_s = max(0.0, waiting.deadline_s - time.monotonic())
                reply = waiting.request.wait(remaining_s)
                self._send(waiting.query, waiting.reply_key, _reply_message(waiting.request.name, reply))
            except Exception:
                self._count("errors")
                with contextlib.suppress(Exception):
                    waiting.query.drop()

    def _send(self, query: Any, key: str, message: CommandReplyMessage) -> None:
        # Reply on the queryable's own key (the query's key could be a wildcard), then drop the query
        # so Zenoh sends the final message at once and the client's get() returns without waiting.
        # Counted before the drop: a client's get() ends on the final message, and then sees the count.
        try:
            query.reply(key, encode_command_reply(message))
            self._count("answered")
        finally:
            query.drop()

    def _count(self, counter: str) -> None:
        with self._counter_lock:  # incremented from Zenoh threads and the replier
            self._counts[counter] += 1


def _reply_message(name: str, reply: CommandReply | None) -> CommandReplyMessage:
    if reply is None:
        return CommandReplyMessage(
            command=name, accepted=False, status=UNKNOWN_STATUS, reason="no_reply_from_loop"
        )
    return CommandReplyMessage(
        command=name, accepted=reply.accepted, status=reply.status, reason=reply.reason
    )
