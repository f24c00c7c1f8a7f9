"""The precise wake-up of the real-time clock (timerfd on the event loop), without timed assertions.

Every check compares the time a sleep returned against its own deadline (never early), or checks
what ran while it slept; none asserts how late a wake-up may be (that is ``make bench``'s job).
"""

from __future__ import annotations

import asyncio
import os
import sys
import time
from collections.abc import Callable

import pytest

from daemon import wake_timer
from daemon.clock import MonotonicClock
from daemon.loop import run_fixed_rate
from daemon.wake_timer import WakeTimer, open_wake_timer

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # real-clock wake-ups

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="timerfd is Linux's")


def _timer() -> WakeTimer:
    timer = open_wake_timer()
    assert timer is not None
    return timer


@linux_only
def test_the_real_clock_sleeps_on_a_timerfd_on_linux() -> None:
    assert MonotonicClock().wake == "timerfd"
    assert MonotonicClock(precise_wake=False).wake == "asyncio"


@pytest.mark.parametrize("precise_wake", [True, False])
@pytest.mark.parametrize("spin_s", [0.0, 0.0002])
def test_sleep_until_never_returns_before_its_deadline(precise_wake: bool, spin_s: float) -> None:
    clock = MonotonicClock(spin_s=spin_s, precise_wake=precise_wake)

    async def main() -> list[tuple[float, float]]:
        pairs = []
        for delay_s in (0.0003, 0.001, 0.004, 0.0, 0.002):
            deadline_s = clock.now() + delay_s
            await clock.sleep_until(deadline_s)
            pairs.append((deadline_s, clock.now()))
        return pairs

    for deadline_s, returned_s in asyncio.run(main()):
        assert returned_s >= deadline_s


def test_a_deadline_already_gone_returns_at_once_without_yielding() -> None:
    clock = MonotonicClock(spin_s=0.0)
    ran: list[str] = []

    async def main() -> None:
        asyncio.get_running_loop().call_soon(ran.append, "other")
        await clock.sleep_until(clock.now() - 1.0)
        assert ran == [], "a late tick starts at once: nothing else runs before it"
        # A deadline 20 ms ahead: one only 2 ms ahead may already be gone on a loaded machine
        # when the sleep starts (and then, rightly, nothing else runs).
        await clock.sleep_until(clock.now() + 0.02)
        assert ran == ["other"], "a sleep lets the other callbacks run"

    asyncio.run(main())


@linux_only
def test_other_tasks_run_while_the_clock_sleeps_on_the_timer() -> None:
    clock = MonotonicClock(spin_s=0.0)
    seen_during: list[float] = []

    async def other() -> None:
        seen_during.append(clock.now())

    async def main() -> float:
        deadline_s = clock.now() + 0.2  # room for the other task to run on a loaded machine
        task = asyncio.get_running_loop().create_task(other())
        await clock.sleep_until(deadline_s)
        await task
        return deadline_s

    deadline_s = asyncio.run(main())
    assert len(seen_during) == 1 and seen_during[0] < deadline_s


@linux_only
def test_a_cancelled_sleep_frees_the_timer_and_its_expiry_wakes_no_later_sleeper_early() -> None:
    timer = _timer()

    async def main() -> tuple[float, float]:
        loop = asyncio.get_running_loop()
        short = loop.create_task(timer.sleep_until(time.monotonic() + 0.001))
        await asyncio.sleep(0)  # the task has set the timer and waits on it
        assert timer.busy
        short.cancel()
        with pytest.raises(asyncio.CancelledError):
            await short
        assert not timer.busy
        time.sleep(0.003)  # the cancelled deadline is past: an undisarmed timer would be readable now
        deadline_s = time.monotonic() + 0.03
        await timer.sleep_until(deadline_s)
        return deadline_s, time.monotonic()

    deadline_s, returned_s = asyncio.run(main())
    assert returned_s >= deadline_s
    timer.close()


@linux_only
def test_one_timer_takes_one_sleeper_and_the_clock_serves_a_second_one_by_the_loop_timer() -> None:
    timer = _timer()
    clock = MonotonicClock(spin_s=0.0)

    async def main() -> list[tuple[float, float]]:
        loop = asyncio.get_running_loop()
        first = loop.create_task(timer.sleep_until(time.monotonic() + 0.01))
        await asyncio.sleep(0)
        with pytest.raises(RuntimeError, match="already has a sleeper"):
            await timer.sleep_until(time.monotonic() + 0.01)
        await first

        async def sleeper(delay_s: float) -> tuple[float, float]:
            deadline_s = clock.now() + delay_s
            await clock.sleep_until(deadline_s)
            return deadline_s, clock.now()

        return list(await asyncio.gather(sleeper(0.004), sleeper(0.002)))

    for deadline_s, returned_s in asyncio.run(main()):
        assert returned_s >= deadline_s
    timer.close()


def _count_reached(items: list[float], count: int) -> Callable[[], bool]:
    return lambda: len(items) >= count


@linux_only
def test_the_clock_follows_a_new_event_loop() -> None:
    clock = MonotonicClock(spin_s=0.0)
    for _ in range(3):  # asyncio.run: a new loop each time; the timerfd is registered with each
        starts: list[float] = []
        stats = asyncio.run(run_fixed_rate(clock, 500.0, starts.append, _count_reached(starts, 5)))
        assert stats.ticks == 5
        assert (stats.lateness_s >= 0.0).all()


@linux_only
def test_a_closed_timer_refuses_to_sleep_and_its_descriptor_is_closed() -> None:
    timer = _timer()
    descriptor = timer._timer.fd
    asyncio.run(timer.sleep_until(time.monotonic() + 0.001))
    timer.close()
    timer.close()  # twice is harmless
    with pytest.raises(OSError):
        os.fstat(descriptor)
    with pytest.raises(RuntimeError, match="closed"):
        asyncio.run(timer.sleep_until(time.monotonic() + 0.001))


def test_without_timerfd_the_clock_sleeps_on_the_loop_timer(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "platform", "darwin")
    assert open_wake_timer() is None

    def no_timerfd() -> None:
        raise OSError("no timerfd here")

    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(wake_timer, "_LibcTimerFd", no_timerfd)
    monkeypatch.setattr(wake_timer, "_OsTimerFd", no_timerfd)
    assert open_wake_timer() is None
    clock = MonotonicClock(spin_s=0.0)
    assert clock.wake == "asyncio"
    deadline_s = clock.now() + 0.003
    asyncio.run(clock.sleep_until(deadline_s))
    assert clock.now() >= deadline_s
