"""Publishes the daemon's state on Zenoh: ``<prefix>/state`` for the AR headset (every tick, or at
``zenoh.state_rate_hz``) and ``<prefix>/state/display`` for viewers (at ``zenoh.display_rate_hz``)."""

from __future__ import annotations

from typing import Any

from protocol.keys import Keys
from protocol.state import StateMessage, encode_state


class StatePublisher:
    """Puts each state message on Zenoh, at most at ``rate_hz``.

    The control stream uses DROP congestion control and real-time priority: a slow subscriber makes
    messages drop, it never blocks the control loop. A put that no subscriber matches costs the
    daemon almost nothing; one that some subscriber matches costs it the send, which is why viewers
    take the display key, at a display's rate, and not the headset's.

    Args:
        session: an open ``zenoh.Session``.
        keys: the key expressions.
        rate_hz: publish at most this often [Hz]; None publishes every state.
        key: the key expression to publish on (default: ``keys.state``).
    """

    def __init__(self, session: Any, keys: Keys, rate_hz: float | None, key: str | None = None) -> None:
        import zenoh

        self._publisher = session.declare_publisher(
            keys.state if key is None else key,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._period_s = 0.0 if rate_hz is None else 1.0 / rate_hz
        self._last_t: float | None = None
        self.published = 0

    def show(self, state: StateMessage) -> None:
        # The tolerance keeps a 100 Hz publisher on a 200 Hz loop at exactly every second tick.
        if self._last_t is not None and state.t - self._last_t < self._period_s - 1e-6:
            return
        self._last_t = state.t
        self._publisher.put(encode_state(state))
        self.published += 1

    def close(self) -> None:
        self._publisher.undeclare()
