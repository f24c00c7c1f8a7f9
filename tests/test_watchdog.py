"""The loop watchdog (fake clock for the decision, a real thread for the reaction) and bounded calls."""

from __future__ import annotations

import logging
import threading
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from daemon.act.bounded_call import CallOutcome, call_with_timeout
from daemon.decide.watchdog import THREAD_NAME, LoopWatchdog

WAIT_S = 2.0  # bound on every wait for a thread's reaction (they take milliseconds)


class FakeTime:
    """A monotonic time line the test moves by hand."""

    def __init__(self, now_s: float = 0.0) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


class Expirations:
    """Records on_expire calls (stall duration, calling thread) and signals each one."""

    def __init__(self, raise_error: bool = False) -> None:
        self.stalls_s: list[float] = []
        self.threads: list[str] = []
        self.raise_error = raise_error
        self.event = threading.Event()

    def __call__(self, stall_s: float) -> None:
        self.stalls_s.append(stall_s)
        self.threads.append(threading.current_thread().name)
        self.event.set()
        if self.raise_error:
            raise RuntimeError("robot.stop exploded")

    def wait(self, count: int) -> bool:
        deadline_s = time.monotonic() + WAIT_S
        while len(self.stalls_s) < count and time.monotonic() < deadline_s:
            self.event.wait(0.01)
            self.event.clear()
        return len(self.stalls_s) >= count


# -- the decision, with a fake clock and no thread ---------------------------------------------


def test_nothing_to_watch_before_arm_or_kick() -> None:
    expirations = Expirations()
    watchdog = LoopWatchdog(0.1, expirations, now_s=FakeTime())
    assert watchdog.check(100.0) is False
    assert expirations.stalls_s == [] and watchdog.expirations == 0 and watchdog.last_stall_s is None


def test_fires_once_per_stall_and_a_kick_rearms() -> None:
    clock = FakeTime(0.0)
    expirations = Expirations()
    watchdog = LoopWatchdog(0.1, expirations, now_s=clock)
    watchdog.arm()
    assert watchdog.check(0.1) is False  # exactly the timeout is not yet a stall
    assert watchdog.check(0.125) is True
    assert expirations.stalls_s == [pytest.approx(0.125)]
    assert watchdog.check(0.5) is True and watchdog.expired
    assert watchdog.check(3.0) is True
    assert watchdog.expirations == 1 and len(expirations.stalls_s) == 1

    clock.now_s = 3.0
    watchdog.kick()
    assert not watchdog.expired
    assert watchdog.check(3.05) is False
    clock.now_s = 3.2
    assert watchdog.check() is True  # reads the injected clock
    assert watchdog.expirations == 2
    assert watchdog.last_stall_s == pytest.approx(0.2)


def test_a_kick_that_ends_a_reported_stall_returns_its_whole_length() -> None:
    clock = FakeTime(0.0)
    watchdog = LoopWatchdog(0.1, Expirations(), now_s=clock)
    watchdog.arm()
    clock.now_s = 0.05
    assert watchdog.kick() is None  # in time
    assert watchdog.check(0.2) is True  # reported 0.15 s into the stall
    clock.now_s = 0.42
    assert watchdog.kick() == pytest.approx(0.37)  # the loop is back: the whole stall
    assert watchdog.last_stall_s == pytest.approx(0.15)
    clock.now_s = 0.6
    assert watchdog.kick() is None  # a late kick the watchdog never reported is no stall of its own
    assert watchdog.expirations == 1


def test_kicks_in_time_never_fire() -> None:
    clock = FakeTime(0.0)
    expirations = Expirations()
    watchdog = LoopWatchdog(0.1, expirations, now_s=clock)
    watchdog.arm()
    for tick in range(1, 1000):
        clock.now_s = tick * 0.005  # a 200 Hz loop
        watchdog.kick()
        assert watchdog.check(clock.now_s + 0.099) is False
    assert expirations.stalls_s == []


def test_on_expire_exception_is_logged_not_raised(caplog: pytest.LogCaptureFixture) -> None:
    expirations = Expirations(raise_error=True)
    watchdog = LoopWatchdog(0.1, expirations, now_s=FakeTime())
    watchdog.arm(0.0)
    with caplog.at_level(logging.ERROR, logger="bodylink.safety"):
        assert watchdog.check(1.0) is True
    assert watchdog.expirations == 1
    raised = [record for record in caplog.records if record.exc_info is not None]
    assert raised and "robot.stop exploded" in caplog.text


@given(
    events=st.lists(
        st.tuples(st.sampled_from(["kick", "check"]), st.floats(min_value=0.0, max_value=0.3)),
        max_size=60,
    )
)
def test_at_most_one_expiration_per_kick_interval(events: list[tuple[str, float]]) -> None:
    timeout_s = 0.1
    clock = FakeTime(0.0)
    stalls_s: list[float] = []
    watchdog = LoopWatchdog(timeout_s, stalls_s.append, now_s=clock)
    watchdog.arm()
    fired_in_interval = 0
    saw_stall_in_interval = False
    for kind, gap_s in events:
        clock.now_s += gap_s
        if kind == "kick":
            assert fired_in_interval == (1 if saw_stall_in_interval else 0)
            watchdog.kick()
            fired_in_interval, saw_stall_in_interval = 0, False
        else:
            before = len(stalls_s)
            stalled = watchdog.check()
            fired_in_interval += len(stalls_s) - before
            saw_stall_in_interval = saw_stall_in_interval or stalled
    assert fired_in_interval == (1 if saw_stall_in_interval else 0)
    assert all(stall_s > timeout_s for stall_s in stalls_s)
    assert watchdog.expirations == len(stalls_s)


def test_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        LoopWatchdog(0.0, lambda _: None)
    with pytest.raises(ValueError, match="poll_s"):
        LoopWatchdog(0.1, lambda _: None, poll_s=float("nan"))


# -- the thread --------------------------------------------------------------------------------


@pytest.mark.realtime  # the watchdog thread, waited for in wall time
def test_thread_trips_a_loop_that_never_ticks_and_survives_on_expire_errors() -> None:
    clock = FakeTime(10.0)
    expirations = Expirations(raise_error=True)
    watchdog = LoopWatchdog(0.1, expirations, now_s=clock, poll_s=0.001)
    watchdog.start()
    try:
        assert watchdog.running
        clock.now_s = 10.5  # no kick at all since start()
        assert expirations.wait(1)
        assert expirations.stalls_s[0] == pytest.approx(0.5)
        assert expirations.threads == [THREAD_NAME]
        # on_expire raised: the thread lives on and catches the next stall after a kick.
        watchdog.kick()
        clock.now_s = 11.0
        assert expirations.wait(2)
        assert watchdog.running and watchdog.expirations == 2
    finally:
        assert watchdog.stop()
    assert not watchdog.running
    assert watchdog.stop()  # idempotent


@pytest.mark.realtime  # the watchdog thread
def test_start_twice_is_refused_and_restart_after_stop_works() -> None:
    watchdog = LoopWatchdog(0.1, lambda _: None, now_s=FakeTime())
    watchdog.start()
    try:
        with pytest.raises(RuntimeError, match="already running"):
            watchdog.start()
    finally:
        watchdog.stop()
    watchdog.start()
    assert watchdog.running
    watchdog.stop()
    assert not watchdog.running


@pytest.mark.realtime  # real clock
def test_real_clock_kicked_loop_is_quiet_and_a_stalled_one_is_stopped() -> None:
    expirations = Expirations()
    watchdog = LoopWatchdog(0.25, expirations, poll_s=0.005)
    watchdog.start()
    try:
        end_s = time.monotonic() + 0.2
        while time.monotonic() < end_s:
            watchdog.kick()
            time.sleep(0.005)
        assert expirations.stalls_s == []
        stalled_at_s = time.monotonic()
        assert expirations.wait(1)  # the "loop" has stopped kicking
        assert time.monotonic() - stalled_at_s < WAIT_S
    finally:
        watchdog.stop()


@pytest.mark.realtime  # a thread that hangs, bounds in wall time
def test_a_hanging_stop_does_not_hold_the_watchdog() -> None:
    """The daemon's on_expire: a bounded robot.stop(); a hung one is abandoned, the thread goes on."""
    release = threading.Event()
    outcomes: list[CallOutcome] = []

    def on_expire(_stall_s: float) -> None:
        outcomes.append(call_with_timeout(lambda: release.wait(WAIT_S), 0.02, "robot.stop"))

    clock = FakeTime(0.0)
    watchdog = LoopWatchdog(0.1, on_expire, now_s=clock, poll_s=0.001)
    watchdog.start()
    try:
        clock.now_s = 1.0
        deadline_s = time.monotonic() + WAIT_S
        while not outcomes and time.monotonic() < deadline_s:
            time.sleep(0.001)
        watchdog.kick()
        clock.now_s = 2.0
        while len(outcomes) < 2 and time.monotonic() < deadline_s:
            time.sleep(0.001)
        assert [outcome.finished for outcome in outcomes] == [False, False]
    finally:
        release.set()
        assert watchdog.stop()


# -- bounded calls -----------------------------------------------------------------------------


@pytest.mark.realtime  # a thread, a wall-time bound
def test_bounded_call_that_returns() -> None:
    calls: list[str] = []
    outcome = call_with_timeout(lambda: calls.append(threading.current_thread().name), 1.0, "robot.stop")
    assert outcome.ok and outcome.finished and outcome.error is None
    assert calls == ["bodylink-call-robot.stop"]  # ran in its own thread
    assert 0.0 <= outcome.elapsed_s < 1.0
    assert "done" in outcome.describe()


@pytest.mark.realtime  # a thread, a wall-time bound
def test_bounded_call_that_raises_is_caught_and_logged(caplog: pytest.LogCaptureFixture) -> None:
    def fail() -> None:
        raise ConnectionError("arm unreachable")

    with caplog.at_level(logging.ERROR, logger="bodylink.safety"):
        outcome = call_with_timeout(fail, 1.0, "robot.stop")
    assert outcome.finished and not outcome.ok
    assert isinstance(outcome.error, ConnectionError)
    assert "ConnectionError: arm unreachable" in outcome.describe()
    logged = [record for record in caplog.records if record.exc_info is not None]
    assert logged and "Traceback" in caplog.text and "arm unreachable" in caplog.text


@pytest.mark.realtime  # a thread that hangs, bounds in wall time
def test_bounded_call_that_hangs_returns_in_time(caplog: pytest.LogCaptureFixture) -> None:
    release = threading.Event()
    finished = threading.Event()

    def hang() -> None:
        release.wait(WAIT_S)
        finished.set()

    with caplog.at_level(logging.WARNING, logger="bodylink.safety"):
        started_s = time.monotonic()
        outcome = call_with_timeout(hang, 0.05, "robot.stop")
        waited_s = time.monotonic() - started_s
        assert not outcome.finished and outcome.error is None and not outcome.ok
        assert outcome.elapsed_s >= 0.05 and waited_s < 0.05 + 0.5
        assert "no answer within" in outcome.describe()
        release.set()
        assert finished.wait(WAIT_S)
        deadline_s = time.monotonic() + WAIT_S
        while "after the caller had given up" not in caplog.text and time.monotonic() < deadline_s:
            time.sleep(0.001)
    assert "after the caller had given up" in caplog.text


@pytest.mark.parametrize("timeout_s", [0.0, -1.0, float("nan"), float("inf")])
def test_bounded_call_rejects_bad_timeouts(timeout_s: float) -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        call_with_timeout(lambda: None, timeout_s, "x")
