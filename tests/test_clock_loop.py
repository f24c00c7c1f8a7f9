"""The clocks and the fixed-rate loop: absolute tick grid, no drift, skipped ticks, no catch-up burst.

Everything runs on :class:`SimulatedClock`; a slow step is modelled by ``clock.advance()`` inside the
step. Only the ``MonotonicClock.sleep_until`` checks use real time, with generous bounds.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.clock import MonotonicClock, SimulatedClock
from daemon.loop import LoopStats, run_fixed_rate

pytestmark = pytest.mark.slow  # real-clock loop runs

RATE_HZ = 200.0
PERIOD_S = 1.0 / RATE_HZ
TOLERANCE_S = 1e-9


@dataclass
class ScriptedSteps:
    """A step that lasts a scripted time on the simulated clock, and records when each tick started.

    Attributes:
        clock: the simulated clock the loop runs on.
        durations_s: how long each step takes [s]; the loop stops after the last one.
        starts_s: the ``now_s`` every step received [s].
        ends_s: the clock time at the end of every step [s].
    """

    clock: SimulatedClock
    durations_s: Sequence[float]
    starts_s: list[float] = field(default_factory=list)
    ends_s: list[float] = field(default_factory=list)

    def step(self, now_s: float) -> None:
        assert now_s == self.clock.now(), "the step receives the clock time at the tick's start"
        self.starts_s.append(now_s)
        self.clock.advance(self.durations_s[len(self.ends_s)])
        self.ends_s.append(self.clock.now())

    def should_stop(self) -> bool:
        return len(self.starts_s) >= len(self.durations_s)


def run_script(
    durations_s: Sequence[float], rate_hz: float = RATE_HZ, start_s: float = 10.0
) -> tuple[ScriptedSteps, LoopStats]:
    clock = SimulatedClock(start_s=start_s)
    script = ScriptedSteps(clock, durations_s)
    stats = asyncio.run(run_fixed_rate(clock, rate_hz, script.step, script.should_stop))
    return script, stats


def test_ticks_land_on_the_absolute_grid() -> None:
    script, stats = run_script([0.0002] * 50)

    expected = 10.0 + np.arange(50) * PERIOD_S
    np.testing.assert_allclose(script.starts_s, expected, rtol=0.0, atol=TOLERANCE_S)
    assert stats.ticks == 50
    assert stats.missed_ticks == 0
    np.testing.assert_allclose(stats.lateness_s, np.zeros(50), atol=TOLERANCE_S)


def test_a_late_tick_does_not_shift_later_deadlines() -> None:
    # Step 3 lasts 1.5 periods: tick 4 starts half a period late, tick 5 is back on the grid.
    durations = [0.0] * 12
    durations[3] = 1.5 * PERIOD_S
    script, stats = run_script(durations)

    expected = 10.0 + np.arange(12) * PERIOD_S
    expected[4] += 0.5 * PERIOD_S
    np.testing.assert_allclose(script.starts_s, expected, rtol=0.0, atol=TOLERANCE_S)
    assert stats.missed_ticks == 0
    lateness = np.zeros(12)
    lateness[4] = 0.5 * PERIOD_S
    np.testing.assert_allclose(stats.lateness_s, lateness, atol=TOLERANCE_S)


def test_an_overrun_skips_and_counts_ticks_without_a_catch_up_burst() -> None:
    # Step 3 lasts 3.5 periods (ends at 6.5 periods): the slots due at 4 and 5 periods are skipped,
    # the slot due at 6 runs half a period late, and from 7 on the grid is kept.
    durations = [0.0] * 12
    durations[3] = 3.5 * PERIOD_S
    script, stats = run_script(durations)

    grid_slots = np.array([0, 1, 2, 3, 6, 7, 8, 9, 10, 11, 12, 13])
    expected = 10.0 + grid_slots * PERIOD_S
    expected[4] += 0.5 * PERIOD_S
    np.testing.assert_allclose(script.starts_s, expected, rtol=0.0, atol=TOLERANCE_S)
    assert stats.ticks == 12
    assert stats.missed_ticks == 2
    assert stats.lateness_s[4] == pytest.approx(0.5 * PERIOD_S, abs=TOLERANCE_S)

    gaps = np.diff(script.starts_s)
    short = np.flatnonzero(gaps < PERIOD_S - TOLERANCE_S)
    # The only gap shorter than a period is from the one late tick to its on-grid successor.
    assert short.tolist() == [4]
    assert gaps[4] == pytest.approx(0.5 * PERIOD_S, abs=TOLERANCE_S)


def test_a_step_of_whole_periods_skips_exactly_the_slots_it_covered() -> None:
    durations = [0.0] * 6
    durations[1] = 5.25 * PERIOD_S  # ends 0.25 period after slot 6's deadline
    script, stats = run_script(durations)

    assert stats.missed_ticks == 4  # slots 2..5
    slots = (np.array(script.starts_s) - np.array(stats.lateness_s) - 10.0) / PERIOD_S
    np.testing.assert_allclose(slots, [0, 1, 6, 7, 8, 9], atol=1e-6)


# A power-of-two rate and step durations in multiples of 1/1024 s keep every sum exact in binary
# floating point, so the invariants below hold with ==, grid coincidences included.
EXACT_RATE_HZ = 128.0
EXACT_PERIOD_S = 1.0 / EXACT_RATE_HZ
durations_strategy = st.lists(
    st.integers(min_value=0, max_value=48).map(lambda n: n / 1024.0), min_size=1, max_size=60
)


@settings(max_examples=200, deadline=None)
@given(durations_s=durations_strategy)
def test_tick_grid_invariants_for_any_step_durations(durations_s: list[float]) -> None:
    start_s = 4.0
    script, stats = run_script(durations_s, rate_hz=EXACT_RATE_HZ, start_s=start_s)
    starts = script.starts_s
    lateness = stats.lateness_s.tolist()
    assert stats.ticks == len(durations_s) == len(starts)
    deadlines = [s - late for s, late in zip(starts, lateness, strict=True)]
    slots = [(d - start_s) / EXACT_PERIOD_S for d in deadlines]

    assert slots[0] == 0.0 and lateness[0] == 0.0
    for i, slot in enumerate(slots):
        assert slot == math.floor(slot), "every tick is due on the absolute grid"
        assert 0.0 <= lateness[i] < EXACT_PERIOD_S, "a tick a whole period late is skipped, not run"
    for i in range(1, len(starts)):
        previous_end = script.ends_s[i - 1]
        assert slots[i] > slots[i - 1]
        # A tick starts at its deadline, or at once when the previous step ran past it.
        assert starts[i] == max(previous_end, deadlines[i])
        # Skipping goes only as far as needed: the tick run is the latest one already due.
        assert slots[i] == slots[i - 1] + 1 or deadlines[i] <= previous_end
        if starts[i] - starts[i - 1] < EXACT_PERIOD_S:
            assert lateness[i - 1] > 0.0, "only the tick after a late one comes sooner than a period"
        if lateness[i - 1] + durations_s[i - 1] < EXACT_PERIOD_S:
            assert lateness[i] == 0.0, "a short step puts the loop back on the grid at once"
    # Every grid slot was either run or counted as missed, including those the last step overran
    # (a slot is missed once its successor's deadline has passed).
    overrun_by_last_step = max(0, math.floor((script.ends_s[-1] - deadlines[-1]) / EXACT_PERIOD_S) - 1)
    assert stats.missed_ticks == slots[-1] + 1 - stats.ticks + overrun_by_last_step


def test_the_loop_stops_before_the_first_tick_when_asked() -> None:
    clock = SimulatedClock(start_s=1.0)
    calls: list[float] = []
    stats = asyncio.run(run_fixed_rate(clock, RATE_HZ, calls.append, lambda: True))
    assert calls == [] and stats.ticks == 0 and stats.lateness_s.size == 0


def test_the_loop_keeps_counting_into_given_stats() -> None:
    clock = SimulatedClock()
    stats = LoopStats(ticks=0, missed_ticks=3)
    count = [0]

    def step(now_s: float) -> None:
        count[0] += 1

    result = asyncio.run(run_fixed_rate(clock, RATE_HZ, step, lambda: count[0] >= 5, stats))
    assert result is stats
    assert stats.ticks == 5 and stats.missed_ticks == 3
    assert clock.now() == pytest.approx(4 * PERIOD_S, abs=TOLERANCE_S)


# --- the clocks ----------------------------------------------------------------------------------


def test_simulated_clock_jumps_forward_only_and_yields() -> None:
    clock = SimulatedClock(start_s=5.0)
    with pytest.raises(ValueError, match="cannot go back"):
        clock.advance(-0.1)
    clock.advance(0.25)
    assert clock.now() == 5.25

    ran: list[str] = []

    async def other() -> None:
        ran.append("other")

    async def main() -> None:
        task = asyncio.create_task(other())
        await clock.sleep_until(7.0)
        assert ran == ["other"], "sleep_until lets other tasks run"
        await clock.sleep_until(6.0)  # a deadline in the past does not move time back
        await task

    asyncio.run(main())
    assert clock.now() == 7.0


@pytest.mark.realtime
@pytest.mark.parametrize("spin_s", [0.0, 0.0005, 0.005])
def test_monotonic_sleep_until_returns_at_or_after_its_deadline(spin_s: float) -> None:
    clock = MonotonicClock(spin_s=spin_s)

    async def main() -> list[tuple[float, float, float]]:
        observed = []
        for delay_s in (0.0, 0.002, 0.015, -1.0):  # -1: a deadline already gone returns at once
            called_s = clock.now()
            deadline_s = called_s + delay_s
            await clock.sleep_until(deadline_s)
            observed.append((called_s, deadline_s, time.monotonic()))
        return observed

    for called_s, deadline_s, returned_s in asyncio.run(main()):
        assert returned_s >= deadline_s
        # Generous: only catches a sleep that is grossly wrong; this is not a timing benchmark.
        assert returned_s - max(called_s, deadline_s) < 0.5


def test_monotonic_clock_rejects_a_negative_spin() -> None:
    with pytest.raises(ValueError, match="spin_s"):
        MonotonicClock(spin_s=-0.001)


@pytest.mark.realtime
def test_real_time_loop_ticks_are_never_early() -> None:
    clock = MonotonicClock()
    starts: list[float] = []
    stats = asyncio.run(run_fixed_rate(clock, RATE_HZ, starts.append, lambda: len(starts) >= 10))
    assert stats.ticks == 10
    assert np.all(stats.lateness_s >= 0.0)
    # Each start is the tick's deadline plus its lateness; deadlines step by exactly one period
    # whenever no tick was skipped.
    deadlines = np.array(starts) - stats.lateness_s
    if stats.missed_ticks == 0:
        np.testing.assert_allclose(np.diff(deadlines), PERIOD_S, atol=1e-9)


def test_what_the_daemon_built_is_frozen_out_of_the_collector_while_it_runs() -> None:
    """A full garbage collection scans only what the loop makes: the start-up's objects (model, adapters,
    config) are frozen for the run (``gc.freeze``) and unfrozen after it."""
    import gc

    from daemon.config.models import Config
    from daemon.runtime import Daemon

    config = Config.model_validate({"zenoh": {"enabled": False}, "task": {"enabled": False}})
    frozen_during: list[int] = []
    with Daemon(config, SimulatedClock(0.0)) as daemon:
        before = gc.get_freeze_count()
        asyncio.run(
            daemon.run(duration_s=0.02, on_tick=lambda now_s: frozen_during.append(gc.get_freeze_count()))
        )
    assert before == 0 and frozen_during and min(frozen_during) > 10_000  # the daemon's objects, and more
    assert gc.get_freeze_count() == 0
