"""The operator's side of the command protocol: send one command, or read one state, and leave.

Each call opens a short-lived Zenoh session in client mode that connects to the daemon (the
daemon's ``listen`` endpoints, as its config names them), listens on nothing and scouts nothing,
so ``bodylink arm`` on the robot PC reaches that PC's daemon and nothing else. A client session
routes its queries through the node it is connected to, so a get issued right after opening
reaches the daemon's queryables without waiting for declarations to propagate.
"""

from __future__ import annotations

import contextlib
import json
import threading
from typing import Any

from daemon.config.models import ZenohConfig
from daemon.report.zenoh_security import apply_security
from daemon.report.zenoh_session import ZenohError
from protocol.codec import MAX_PAYLOAD_BYTES, decode_bounded
from protocol.commands import (
    CommandCodecError,
    CommandReplyMessage,
    CommandRequestMessage,
    decode_command_reply,
    encode_command_request,
)
from protocol.keys import Keys
from protocol.state import StateMessage

ZENOH_INSTALL_HINT = "the command client needs the Zenoh Python bindings: pip install 'eclipse-zenoh>=1.0,<2'"

# A daemon listening on every interface is reached on the loopback one (same host: the usual case).
_UNSPECIFIED_HOSTS = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}


def daemon_endpoints(config: ZenohConfig) -> tuple[str, ...]:
    """The endpoints a client connects to in order to reach the daemon configured by ``config``.

    The daemon's ``listen`` endpoints, with an unspecified host (``0.0.0.0``, ``[::]``) replaced by
    loopback; a daemon that listens on nothing is reached through the nodes it connects to (a router).
    """
    endpoints = config.listen or config.connect
    return tuple(_loopback_if_unspecified(endpoint) for endpoint in endpoints)


def _loopback_if_unspecified(endpoint: str) -> str:
    protocol, _, address = endpoint.partition("/")
    host, sep, rest = address.rpartition(":")
    if sep and host in _UNSPECIFIED_HOSTS:
        return f"{protocol}/{_UNSPECIFIED_HOSTS[host]}:{rest}"
    return endpoint


def client_zenoh_config(config: ZenohConfig) -> Any:
    """A ``zenoh.Config`` in client mode, connected only to :func:`daemon_endpoints`, listening on nothing."""
    import zenoh

    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps("client"))
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("scouting/gossip/enabled", "false")
    zc.insert_json5("listen/endpoints", "[]")
    zc.insert_json5("connect/endpoints", json.dumps(list(daemon_endpoints(config))))
    # The daemon's own credentials (zenoh.security): a daemon opened to the network refuses others.
    apply_security(zc, config.security, prefix=config.prefix, role="client")
    return zc


def _open_client(config: ZenohConfig) -> Any | None:
    """An open client session, or None when no endpoint accepted the connection (no daemon there)."""
    try:
        import zenoh
    except ImportError as error:
        raise ZenohError(ZENOH_INSTALL_HINT) from error
    if not daemon_endpoints(config):
        return None
    # Built outside the try: an unsafe password file is an error of its own, not "no daemon".
    zc = client_zenoh_config(config)
    try:
        return zenoh.open(zc)
    except Exception:  # ZError "Unable to connect": no daemon there, or it refused our credentials
        return None


def send_command(
    config: ZenohConfig, name: str, argument: str | None, timeout_s: float
) -> CommandReplyMessage | None:
    """Send one operator command to the daemon and return its reply.

    Args:
        config: the daemon's Zenoh config (its prefix and endpoints).
        name: one of :data:`protocol.keys.COMMANDS`.
        argument: the mode name for ``mode``; None otherwise.
        timeout_s: how long to wait for the reply [s] (the daemon answers within its own reply
            timeout, 1 s by default, even when its loop is stuck).

    Returns:
        The first valid reply, or None when no daemon answered (none reachable, none serving the key,
        or no valid reply within ``timeout_s``).

    Raises:
        ValueError: ``name`` is not a command.
        ZenohError: the Zenoh bindings are not installed.
    """
    key = Keys(config.prefix).command(name)
    payload = encode_command_request(CommandRequestMessage(argument=argument))
    session = _open_client(config)
    if session is None:
        return None
    try:
        for reply in session.get(key, payload=payload, timeout=timeout_s):
            sample = reply.ok
            if sample is None or len(sample.payload) > MAX_PAYLOAD_BYTES:
                continue  # an error reply, or garbage from something that is not a daemon
            with contextlib.suppress(CommandCodecError):
                return decode_command_reply(sample.payload.to_bytes())
        return None
    finally:
        session.close()


class _StateCodecError(ValueError):
    """A state payload that does not decode (only used to skip it)."""


def read_state(config: ZenohConfig, timeout_s: float) -> StateMessage | None:
    """The next state message the daemon publishes, or None if none arrives within ``timeout_s`` [s].

    Raises:
        ZenohError: the Zenoh bindings are not installed.
    """
    session = _open_client(config)
    if session is None:
        return None
    received = threading.Event()
    first: list[StateMessage] = []

    def on_sample(sample: Any) -> None:  # runs on a Zenoh thread: must not raise
        try:
            if received.is_set() or len(sample.payload) > MAX_PAYLOAD_BYTES:
                return
            first.append(decode_bounded(StateMessage, sample.payload.to_bytes(), _StateCodecError, "state"))
            received.set()
        except Exception:
            return  # a malformed state is skipped; the next tick brings another

    try:
        subscriber = session.declare_subscriber(Keys(config.prefix).state, on_sample)
        try:
            received.wait(timeout_s)
        finally:
            with contextlib.suppress(Exception):
                subscriber.undeclare()
        return first[0] if first else None
    finally:
        session.close()
