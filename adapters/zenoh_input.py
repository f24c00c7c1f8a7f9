"""What every adapter fed by a Zenoh subscription on the daemon's session shares.

The HoloLens head pose and the bridged inputs arrive the same way: the daemon's own session (never
a private one), a callback on a Zenoh thread that stamps the sample on receipt, ignores DELETE,
rejects an oversized payload before copying it out of Zenoh, and lets nothing escape.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from adapters.base import AdapterInitError, AdapterUnavailable
from adapters.registry import AdapterContext

ZENOH_INSTALL_HINT = "needs the Zenoh Python bindings: pip install 'eclipse-zenoh>=1.0,<2'"


def daemon_session(context: AdapterContext, adapter: str, what: str) -> tuple[Any, Any]:
    """The daemon's Zenoh session and ``zenoh.SampleKind.PUT``.

    Args:
        context: the adapter context (its ``zenoh_session`` opens the daemon's session on first use).
        adapter: the adapter's name, for the error.
        what: what arrives over Zenoh, for the error (``"the headset pose"``).

    Raises:
        AdapterUnavailable: the ``eclipse-zenoh`` package is missing.
        AdapterInitError: the run has no Zenoh session.
    """
    try:
        import zenoh
    except ImportError as error:
        raise AdapterUnavailable(adapter, ZENOH_INSTALL_HINT) from error
    session = context.zenoh_session() if context.zenoh_session is not None else None
    if session is None:
        raise AdapterInitError(adapter, f"{what} arrives over Zenoh: set zenoh.enabled: true")
    return session, zenoh.SampleKind.PUT


def payload_callback(
    now_s: Callable[[], float],
    put_kind: Any,
    max_payload_bytes: int,
    handle_payload: Callable[[bytes, float], object],
    count_dropped: Callable[[], None],
) -> Callable[[Any], None]:
    """A subscriber callback that hands ``handle_payload(bytes, receive_time_s)`` each PUT payload.

    The receipt time is read first, before any decoding; an oversized payload or any exception is
    counted with ``count_dropped`` and never raised into the Zenoh thread.
    """

    def on_sample(sample: Any) -> None:
        try:
            receive_time_s = now_s()
            if sample.kind != put_kind:
                return  # a DELETE on the key carries no sample
            zbytes = sample.payload
            if len(zbytes) > max_payload_bytes:  # reject before copying it out of Zenoh
                count_dropped()
                return
            handle_payload(zbytes.to_bytes(), receive_time_s)
        except Exception:
            count_dropped()

    return on_sample


def undeclare_quietly(*subscribers: Any) -> None:
    """Undeclare each subscriber that exists; the session may already be closed (nothing left then)."""
    for subscriber in subscribers:
        if subscriber is not None:
            with contextlib.suppress(Exception):
                subscriber.undeclare()
