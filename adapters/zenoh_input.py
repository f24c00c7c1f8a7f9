"""What every adapter fed by a Zenoh subscription on the daemon's session shares.

The HoloLens head pose and the bridged inputs arrive the same way: the daemon's own session (never
a private one), a callback on a Zenoh thread that stamps the sample on receipt, ignores DELETE,
rejects an oversized payload before copying it out of Zenoh, and lets nothing escape.

Their drops are reported the same way too (:class:`DropLog`): counted, the newest reason kept as
the adapter's ``last_drop_reason``, and logged without flooding the log.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from typing import Any

from adapters.base import AdapterInitError, AdapterUnavailable
from adapters.registry import AdapterContext
from common.reasons import DropReason
from protocol.codec import MAX_PAYLOAD_BYTES

ZENOH_INSTALL_HINT = "needs the Zenoh Python bindings: pip install 'eclipse-zenoh>=1.0,<2'"
DROP_SUMMARY_INTERVAL_S = 10.0
"""At most one summary line of further drops per this many seconds [s], per source."""
_DETAIL_MAX_CHARS = 300

logger = logging.getLogger(__name__)


def _printable(text: str) -> str:
    # A sender's text in a log line: one line, bounded, nothing a terminal would interpret.
    short = text[:_DETAIL_MAX_CHARS]
    return "".join(c if c.isprintable() else "?" for c in short) + ("..." if len(text) > len(short) else "")


class DropLog:
    """The drops of one input source: counted, the newest reason kept, logged at a bounded rate.

    The first drop of each kind (the reason's word before ``:``, :class:`common.reasons.DropReason`)
    is logged at WARNING at once, with its reason and detail, so a sender that is wrong in a new way
    is named in the log. Every other drop is summed, and at most one WARNING per
    ``summary_interval_s`` gives their count and the newest reason. A sender that is wrong at any
    rate costs one line per kind, then one line per interval.

    Args:
        source: the source's name in log lines (``hololens``, ``zenoh input bodylink/input/body/x``).
        count_dropped: adds one to the source's drop counter (its mailbox's ``count_dropped``).
        now_s: the daemon's monotonic clock [s], for the summary interval.
        summary_interval_s: the least time between two summary lines [s].
    """

    def __init__(
        self,
        source: str,
        count_dropped: Callable[[], None],
        now_s: Callable[[], float],
        summary_interval_s: float = DROP_SUMMARY_INTERVAL_S,
    ) -> None:
        self._source = source
        self._count_dropped = count_dropped
        self._now_s = now_s
        self._summary_interval_s = summary_interval_s
        self._lock = threading.Lock()  # drops arrive on Zenoh threads
        self._last_reason: str | None = None
        self._kinds_logged: set[str] = set()
        self._unlogged = 0
        self._last_line_s: float | None = None

    @property
    def last_reason(self) -> str | None:
        """The newest drop's reason (``wrong_type:position``), None before the first drop."""
        with self._lock:
            return self._last_reason

    def drop(self, reason: str, detail: str = "", traceback: bool = False) -> None:
        """Count one dropped payload, keep ``reason`` as the newest, log it if it is due. Never raises.

        Args:
            reason: a drop reason, ``kind`` or ``kind:field``.
            detail: the decoder's message (the sender's text: shortened before it is logged).
            traceback: log the exception being handled with the first line of this kind (a bug).
        """
        self._count_dropped()
        with contextlib.suppress(Exception):  # a log handler's failure must not reach a Zenoh thread
            line = self._line_due(reason, detail)
            if line is not None:
                template, args = line
                logger.warning(template, self._source, *args, exc_info=traceback)

    def _line_due(self, reason: str, detail: str) -> tuple[str, tuple[object, ...]] | None:
        now_s = self._now_s()
        kind = reason.split(":", 1)[0]
        with self._lock:
            self._last_reason = reason
            if kind not in self._kinds_logged:
                self._kinds_logged.add(kind)
                self._last_line_s = now_s
                return "%s: dropped a message (%s): %s", (_printable(reason), _printable(detail))
            self._unlogged += 1
            if self._last_line_s is not None and now_s - self._last_line_s < self._summary_interval_s:
                return None
            count, self._unlogged, self._last_line_s = self._unlogged, 0, now_s
        return (
            "%s: dropped %d more messages since the last report (newest: %s: %s)",
            (count, _printable(reason), _printable(detail)),
        )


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
    drops: DropLog,
) -> Callable[[Any], None]:
    """A subscriber callback that hands ``handle_payload(bytes, receive_time_s)`` each PUT payload.

    The receipt time is read first, before any decoding; an oversized payload (``oversized``) or
    any exception (``internal_error``) is reported to ``drops`` and never raised into the Zenoh
    thread.
    """

    def on_sample(sample: Any) -> None:
        try:
            receive_time_s = now_s()
            if sample.kind != put_kind:
                return  # a DELETE on the key carries no sample
            zbytes = sample.payload
            size = len(zbytes)
            if size > max_payload_bytes:  # reject before copying it out of Zenoh
                drops.drop(DropReason.OVERSIZED, f"payload of {size} bytes exceeds {max_payload_bytes}")
                return
            handle_payload(zbytes.to_bytes(), receive_time_s)
        except Exception as error:  # a bug: its traceback goes with the first such line
            drops.drop(DropReason.INTERNAL_ERROR, f"{type(error).__name__}: {error}", traceback=True)

    return on_sample


def declare_payload_subscriber(
    context: AdapterContext,
    adapter: str,
    key: str,
    handle_payload: Callable[[bytes, float], object],
    drops: DropLog,
) -> Any:
    """Subscribe ``handle_payload(bytes, receive_time_s)`` to ``key`` on the daemon's Zenoh session
    (:func:`daemon_session`, :func:`payload_callback`, payloads up to ``MAX_PAYLOAD_BYTES``).

    Returns:
        The subscriber (undeclare it with :func:`undeclare_quietly`).

    Raises:
        AdapterUnavailable: the ``eclipse-zenoh`` package is missing.
        AdapterInitError: the run has no Zenoh session, or the declaration failed.
    """
    session, put_kind = daemon_session(context, adapter, key)
    on_payload = payload_callback(context.now_s, put_kind, MAX_PAYLOAD_BYTES, handle_payload, drops)
    try:
        return session.declare_subscriber(key, on_payload)
    except Exception as error:  # zenoh.ZError and anything the binding raises
        raise AdapterInitError(adapter, f"cannot subscribe to {key}: {error}") from error


def undeclare_quietly(*subscribers: Any) -> None:
    """Undeclare each subscriber that exists; the session may already be closed (nothing left then)."""
    for subscriber in subscribers:
        if subscriber is not None:
            with contextlib.suppress(Exception):
                subscriber.undeclare()
