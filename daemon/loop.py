"""The fixed-rate loop: an absolute tick grid, missed ticks counted, no drift and no catch-up burst.

Tick k is due at ``t0 + k / rate``. After a late tick the next deadline stays on the grid; a tick
that could only start after its successor's deadline is skipped (and counted), never run back to
back with the others. The step
itself (``step(now_s)``) has no timing inside: tests call it directly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from daemon.clock import Clock

# Ticks kept for the lateness percentiles: 82 s at 200 Hz, 16 s at 1 kHz (128 KB). Written through
# once when made (np.full), so its pages are resident from the start: a fixed cost, not RSS growth
# while it fills (np.zeros pages are committed only as they are first written).
LATENESS_WINDOW = 16_384


@dataclass
class LoopStats:
    """Counters of a running loop.

    Attributes:
        ticks: steps executed.
        missed_ticks: grid ticks skipped because a step ended after their deadline.
        lateness_s: the most recent start-lateness samples [s] (tick start minus its deadline).
    """

    ticks: int = 0
    missed_ticks: int = 0
    _lateness_s: np.ndarray = field(default_factory=lambda: np.full(LATENESS_WINDOW, 0.0))

    def record_lateness(self, lateness_s: float) -> None:
        self._lateness_s[self.ticks % LATENESS_WINDOW] = lateness_s

    @property
    def lateness_s(self) -> np.ndarray:
        return self._lateness_s[: min(self.ticks, LATENESS_WINDOW)].copy()


async def run_fixed_rate(
    clock: Clock,
    rate_hz: float,
    step: Callable[[float], object],
    should_stop: Callable[[], bool],
    stats: LoopStats | None = None,
) -> LoopStats:
    """Call ``step(now_s)`` on the tick grid until ``should_stop()`` is true.

    Args:
        clock: the time source (real or simulated).
        rate_hz: ticks per second [Hz].
        step: one control step; receives the clock time at the tick's start [s].
        should_stop: checked before every tick.
        stats: counters to update (a new one if None).

    Returns:
        The counters.
    """
    stats = stats if stats is not None else LoopStats()
    period_s = 1.0 / rate_hz
    start_s = clock.now()
    k = 0
    while not should_stop():
        deadline_s = start_s + k * period_s
        await clock.sleep_until(deadline_s)
        if should_stop():
            break
        now_s = clock.now()
        stats.record_lateness(now_s - deadline_s)
        step(now_s)
        stats.ticks += 1
        k += 1
        # A tick more than a whole period late is skipped: at most one late tick runs at once,
        # then the loop is back on the grid (no catch-up burst).
        overrun_s = clock.now() - (start_s + k * period_s)
        if overrun_s >= period_s:
            skipped = int(overrun_s // period_s)
            stats.missed_ticks += skipped
            k += skipped
    return stats
