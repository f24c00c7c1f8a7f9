"""The live view's Zenoh client: the daemon's public keys, the newest message of each, at display rate.

The subscriber's callback (on a Zenoh thread) only keeps the newest payload per key and counts what
it replaces without it being drawn; decoding and drawing happen on the display thread, at the
display's rate, on the newest message only. Nothing here can slow the daemon: it publishes its
state with congestion control DROP, so a viewer that falls behind loses messages, never blocks the
publisher, and a viewer that keeps up still draws only one state per frame.

The session is a client session of the daemon, made by the operator's command client
(:func:`apps.commands.client.client_zenoh_config`): connected only to the daemon's endpoints,
scouting off, and with ``zenoh.security`` the user and password of the config, so a viewer logs in
like any other client and may observe only what its user may.
"""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass
from typing import Any

from apps.commands.client import client_zenoh_config
from daemon.config.models import ZenohConfig
from daemon.report.zenoh_session import ZenohError
from protocol.codec import MAX_PAYLOAD_BYTES
from protocol.keys import Keys
from protocol.session import SessionCodecError, SessionMessage, decode_session
from protocol.state import StateCodecError, StateMessage, decode_state


@dataclass(frozen=True)
class FeedCounts:
    """What the feed saw so far.

    Attributes:
        received: state messages received.
        replaced: states replaced by a newer one before the display took them (not drawn).
        undecodable: states taken that did not decode (skipped; the next one is drawn).
    """

    received: int
    replaced: int
    undecodable: int


class _Newest:
    """The newest payload of one key, and how many were replaced unread (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._payload: bytes | None = None
        self.received = 0
        self.replaced = 0

    def put(self, payload: bytes) -> None:
        with self._lock:
            self.received += 1
            if self._payload is not None:
                self.replaced += 1
            self._payload = payload

    def take(self) -> bytes | None:
        with self._lock:
            payload, self._payload = self._payload, None
            return payload


class LiveFeed:
    """Subscribes to the state and ``<prefix>/session`` of the daemon that ``zenoh`` names: the state
    on ``<prefix>/state/display``, the daemon's copy at the display's rate (``zenoh.display_rate_hz``),
    so that a viewer costs the daemon a few puts a second; on ``<prefix>/state`` if the daemon
    publishes no display copy (``display_rate_hz: null``).

    Args:
        zenoh: the daemon's Zenoh config (prefix, endpoints, this client's credentials).

    Raises:
        ZenohError: the session cannot be opened (no daemon reachable there, or refused credentials).
    """

    def __init__(self, zenoh: ZenohConfig) -> None:
        import zenoh as zenoh_module

        keys = Keys(zenoh.prefix)
        self._state = _Newest()
        self._session_message = _Newest()
        self._undecodable = 0
        self._last_session: SessionMessage | None = None
        try:
            self._zenoh: Any = zenoh_module.open(client_zenoh_config(zenoh))
        except Exception as error:  # zenoh.ZError: "Unable to connect to any of [...]"
            endpoints = ", ".join(zenoh.listen or zenoh.connect)
            reason = str(error).split("  at ")[0]  # without the place in Zenoh's own sources
            raise ZenohError(f"the viewer cannot reach a daemon at {endpoints}: {reason}") from None
        self._subscribers: list[Any] = [
            self._zenoh.declare_subscriber(
                keys.state if zenoh.display_rate_hz is None else keys.state_display, self._keeper(self._state)
            ),
            self._zenoh.declare_subscriber(keys.session, self._keeper(self._session_message)),
        ]

    @staticmethod
    def _keeper(newest: _Newest) -> Any:
        def on_sample(sample: Any) -> None:  # a Zenoh thread: must not raise, must not wait
            try:
                if len(sample.payload) <= MAX_PAYLOAD_BYTES:
                    newest.put(sample.payload.to_bytes())
            except Exception:
                return

        return on_sample

    def newest_state(self) -> StateMessage | None:
        """The newest state not taken yet, decoded; None when none arrived since the last call."""
        payload = self._state.take()
        if payload is None:
            return None
        try:
            return decode_state(payload)
        except StateCodecError:
            self._undecodable += 1
            return None

    def session(self) -> SessionMessage | None:
        """The newest session message received (kept: it comes at changes and once a second)."""
        payload = self._session_message.take()
        if payload is not None:
            with contextlib.suppress(SessionCodecError):
                self._last_session = decode_session(payload)
        return self._last_session

    def counts(self) -> FeedCounts:
        return FeedCounts(self._state.received, self._state.replaced, self._undecodable)

    def close(self) -> None:
        subscriber: Any
        for subscriber in self._subscribers:
            with contextlib.suppress(Exception):
                subscriber.undeclare()
        self._zenoh.close()

    def __enter__(self) -> LiveFeed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
