"""Issue 8, items 7 and 8: a loop stall while still is counted, not a fault; a stale stop ramps to zero
by its deadline.

Mapping (failure mode -> tests):

- a stall while disarmed (real clock, the loop blocked ~300 ms inside a body read, an arm command
  arriving during it): ``test_a_stall_while_disarmed_is_counted_not_a_fault_and_the_daemon_arms_afterwards``
  -- the watchdog thread still stops the arm; no fault; the arm that came during the stall is refused
  (``loop_stalled``: its tick read the inputs before the stall ended); the stall is counted, its whole
  length reported (supervisor, log, recording); an arm afterwards is accepted.
- the same stall while armed or stopping:
  ``test_a_stall_while_armed_or_stopping_is_the_fault_watchdog_expired`` -- the thread stops the arm
  while the loop is still blocked; then ``fault`` ``watchdog_expired``.
- the rule itself, tick by tick on the simulated clock: ``test_the_supervisor_decides_what_a_stall_means``,
  ``test_a_reported_stall_refuses_the_arm_of_its_tick_only``; a disarmed loop whose last tick was long ago
  does not catch up: ``test_a_disarmed_loop_after_a_long_stall_does_not_catch_up``.
- a stale body (real NatNet from a fake Motive that pauses, simulated clock, as fm02):
  ``test_a_stale_body_stop_ramps_to_exactly_zero_at_the_zero_deadline_without_a_step`` -- from the speed
  at the stop's start to exactly zero by ``zero_s``, every step the ramp's own decrement, no cut.
- other stops keep the normal deceleration: ``test_an_operator_stop_keeps_the_normal_stop_deceleration``.
- the profile (hypothesis, through the real limiter):
  ``test_the_stop_profile_is_monotone_meets_the_deadline_within_the_bound``, and the last resort:
  ``test_a_deadline_beyond_the_bound_ramps_at_the_bound_then_cuts``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.failure_helpers import (
    LoopRun,
    MotiveRig,
    ScriptedJoystick,
    loopback_config,
    setter,
    speed,
)
from kit.realtime import wait_until
from kit.robot_tap import RobotTap, tapping

from adapters import registry
from adapters.base import BodyPoseSource, PoseSample
from adapters.natnet.fake_motive import FakeMotiveServer
from daemon.clock import MonotonicClock, SimulatedClock
from daemon.commands.queue import CommandRequest
from daemon.control.robot_model import RobotModel
from daemon.decide.supervisor import SafetySupervisor
from daemon.limit.output_limiter import OutputLimits, limit_command, speed_cap_scale
from daemon.limit.stop_profile import DEADLINE_DECELERATION_BOUND_RAD_S2
from daemon.record import read_recording
from daemon.runtime import Daemon
from protocol.state import StateMessage

pytestmark = pytest.mark.slow  # real-clock runs

TICK_S = 0.005
EPS = 1e-9
WAIT_S = 10.0  # bound on every wait for the loop thread (it takes milliseconds)
STALL_S = 0.3  # how long the loop is blocked (the field saw 100-370 ms)
WATCHDOG_S = 0.2  # 2x the default: a busy test machine alone does not trip it
X = (1.0, 0.0, 0.0)
REST = (0.0, 0.0, 0.0)


# -- a real-clock daemon whose loop blocks once, inside a body read ---------------------------------------


class StallingBody:
    """A body source whose ``latest()`` blocks the loop once, after :attr:`trigger` and while ``when()``
    holds, until the test sets :attr:`release` (bounded by ``WAIT_S``)."""

    def __init__(self, inner: BodyPoseSource, when: Callable[[], bool]) -> None:
        self.inner = inner
        self.when = when
        self.trigger = threading.Event()
        self.release = threading.Event()
        self.entered = threading.Event()
        self.entered_s: float | None = None
        self.left_s: float | None = None

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def latest(self, now_s: float) -> PoseSample | None:
        if self.trigger.is_set() and self.entered_s is None and self.when():
            self.entered_s = time.monotonic()
            self.entered.set()
            self.release.wait(WAIT_S)  # a blocking call inside the event loop
            self.left_s = time.monotonic()
        return self.inner.latest(now_s)

    def health(self, now_s: float) -> str | None:
        return self.inner.health(now_s)


class RealClockRun:
    """A joystick-mode loopback daemon on the real clock, run in a thread until :meth:`finish`.

    The stick is held at rest (``joystick.override``); the body source is a :class:`StallingBody`
    that blocks when the supervisor's status is ``stall_in``.
    """

    def __init__(self, stall_in: str, record_path: Path | None = None) -> None:
        sections: dict[str, Any] = {
            "task": {"enabled": False},
            "safety": {"watchdog_timeout_s": WATCHDOG_S},
        }
        if record_path is not None:
            sections["record"] = {"path": str(record_path), "flush_interval_s": 0.1}
        config = loopback_config("joystick", **sections)
        self.config = config
        built: dict[str, Any] = {}

        def create(slot: str, slot_config: Any, context: registry.AdapterContext) -> Any:
            adapter = registry.create(slot, slot_config, context)
            if slot == "joystick":
                adapter = ScriptedJoystick(adapter)
                adapter.override = REST
            elif slot == "body":
                adapter = StallingBody(adapter, lambda: self.daemon.pipeline.supervisor.status == stall_in)
            built[slot] = adapter
            return adapter

        taps: list[RobotTap] = []
        self.daemon = Daemon(config, MonotonicClock(config.loop.spin_s), create_adapter=tapping(taps, create))
        self.tap = taps[0]
        self.joystick: ScriptedJoystick = built["joystick"]
        self.body: StallingBody = built["body"]
        self.states: list[StateMessage] = []
        self.daemon.pipeline.displays.append(self.states.append)
        self.errors: list[BaseException] = []
        self._thread = threading.Thread(target=self._loop, name="stall-loop")

    def _loop(self) -> None:
        try:
            asyncio.run(self.daemon.run())
        except BaseException as error:  # reported by the test thread
            self.errors.append(error)

    def __enter__(self) -> RealClockRun:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.body.release.set()
        if self._thread.is_alive():  # a test that failed before finish()
            self.daemon.request_stop("test")
            self._thread.join(WAIT_S)
        self.daemon.close()

    def finish(self) -> None:
        """End the run (a controlled stop) and check the loop thread ended cleanly."""
        self.daemon.request_stop("test")
        self._thread.join(WAIT_S)
        assert not self._thread.is_alive() and not self.errors, self.errors

    def submit(self, name: str) -> CommandRequest:
        return self.daemon.pipeline.commands.submit(name, None, "test")

    def reply_to(self, request: CommandRequest) -> tuple[bool, str | None]:
        wait_until(lambda: request.reply is not None, f"the reply to {request.name}", WAIT_S)
        assert request.reply is not None
        return request.reply.accepted, request.reply.reason

    def wait_status(self, status: str) -> None:
        wait_until(lambda: bool(self.states) and self.states[-1].status == status, status, WAIT_S)

    def stall(self, during: Callable[[], object] = lambda: None) -> float:
        """Block the loop (when it next reads the body in ``stall_in``), wait for the watchdog's own
        ``stop()`` while it is blocked, run ``during``, hold it ~``STALL_S``, release; return the
        time of the watchdog's stop (monotonic) [s]."""
        stops_before = len(self.tap.stop_times())
        self.body.trigger.set()
        assert self.body.entered.wait(WAIT_S)
        wait_until(lambda: len(self.tap.stop_times()) > stops_before, "the watchdog's stop", WAIT_S)
        stopped_s = time.monotonic()
        during()
        assert self.body.left_s is None, "the watchdog acted while the loop was still blocked"
        entered_s = self.body.entered_s
        assert entered_s is not None
        time.sleep(max(0.0, entered_s + STALL_S - time.monotonic()))  # the stall itself: real time
        self.body.release.set()
        return stopped_s


@pytest.mark.realtime  # a real-clock loop thread, a real stall
def test_a_stall_while_disarmed_is_counted_not_a_fault_and_the_daemon_arms_afterwards(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    record = tmp_path / "stall.mcap"
    during: list[CommandRequest] = []
    with caplog.at_level(logging.WARNING, logger="bodylink.safety"), RealClockRun("disarmed", record) as run:
        run.wait_status("disarmed")
        run.stall(lambda: during.append(run.submit("arm")))  # the operator arms during the stall
        # The arm that came during the stall: its tick read the inputs before the stall ended.
        assert run.reply_to(during[0]) == (False, "loop_stalled")
        supervisor = run.daemon.pipeline.supervisor
        wait_until(lambda: supervisor.stalls_ended >= 1, "the end of the stall", WAIT_S)
        assert run.states[-1].status == "disarmed", "a stall while still is no fault"
        # Afterwards, with fresh readings, the normal checks decide: the arm is accepted.
        assert run.reply_to(run.submit("arm")) == (True, None)
        run.wait_status("armed")
        run.finish()
    states = run.states
    assert all(state.status != "fault" for state in states)
    assert any("loop_stalled" in state.reasons for state in states)
    assert supervisor.still_stalls >= 1 and supervisor.stalls == supervisor.still_stalls
    # The whole stall is reported (known when the loop kicks again), not only the part until the expiry.
    assert supervisor.longest_still_stall_s >= STALL_S
    assert run.daemon.stats.missed_ticks >= int(STALL_S / TICK_S) - 2, "skipped, not caught up"
    assert "no fault, the arm was still" in caplog.text and "stall over after" in caplog.text
    assert not any(record.levelno >= logging.ERROR for record in caplog.records)
    events = [event for event in read_recording(record).events if event.kind == "stall"]
    assert events and "while still (no fault)" in events[0].detail
    assert all(not np.any(state.joint_velocity_command) for state in states)


@pytest.mark.realtime  # a real-clock loop thread, a real stall
@pytest.mark.parametrize("status", ["armed", "stopping"])
def test_a_stall_while_armed_or_stopping_is_the_fault_watchdog_expired(status: str) -> None:
    with RealClockRun(status) as run:
        run.wait_status("disarmed")
        assert run.reply_to(run.submit("arm")) == (True, None)
        run.joystick.override = X
        wait_until(lambda: speed(run.states[-1]) > 0.2, "the arm moving", WAIT_S)
        if status == "stopping":
            run.submit("stop")  # a 250 ms ramp: the stall comes in it
        run.stall()
        assert not run.tap.inner.active_command_rad_s.any(), "the arm follows the watchdog's stop"
        run.wait_status("fault")
        run.finish()
    left_s = run.body.left_s
    assert left_s is not None
    stalled = [state for state in run.states if state.status == status]
    assert stalled, f"the loop was {status} when it blocked"
    after = [state for state in run.states if state.seq > stalled[-1].seq]
    assert after and all(state.status == "fault" for state in after)
    assert after[0].stop_reason == "watchdog_expired"
    assert all(not np.any(state.joint_velocity_command) for state in after)
    supervisor = run.daemon.pipeline.supervisor
    assert supervisor.stalls >= 1 and supervisor.still_stalls == 0


# -- the rule, tick by tick -----------------------------------------------------------------------------


def test_the_supervisor_decides_what_a_stall_means() -> None:
    supervisor = SafetySupervisor()
    assert supervisor.loop_stalled(0.15, 1.0) is False and supervisor.status == "disarmed"
    supervisor.stall_ended(0.31)
    assert (supervisor.still_stalls, supervisor.longest_still_stall_s) == (1, 0.31)
    assert supervisor.arm([], 2.0) is None
    assert supervisor.loop_stalled(0.12, 3.0) is True
    assert (supervisor.status, supervisor.stop_reason) == ("fault", "watchdog_expired")
    supervisor.stall_ended(0.9)  # an armed stall's length is not a still one's
    assert (supervisor.still_stalls, supervisor.longest_still_stall_s) == (1, 0.31)
    assert supervisor.loop_stalled(0.2, 4.0) is False  # in fault the arm is still: counted only
    assert (supervisor.status, supervisor.stop_reason) == ("fault", "watchdog_expired")
    assert supervisor.still_stalls == 2
    assert supervisor.clear_fault([], 5.0) is None
    assert supervisor.arm([], 6.0) is None
    supervisor.stop("operator_stop:test", 7.0)
    assert supervisor.loop_stalled(0.2, 7.1) is True and supervisor.status == "fault"
    assert supervisor.stalls == 4


def test_a_reported_stall_refuses_the_arm_of_its_tick_only() -> None:
    config = loopback_config("joystick", task={"enabled": False})
    with LoopRun.start(config, joystick=ScriptedJoystick) as run:
        joystick = run.joystick
        joystick.override = REST
        pipeline = run.pipeline

        def stall_with_an_arm_in_it() -> None:
            pipeline.report_stall(0.25)  # what the watchdog thread does while the loop is blocked
            run.requests.append((0.5, pipeline.commands.submit("arm", None, "test")))

        run.at(0.5, stall_with_an_arm_in_it)
        run.at(0.5 + 3 * TICK_S, lambda: pipeline.report_stall_end(0.31))
        run.arm_at(0.6)
        run.run(0.8)
        replies = [(t, r.reply.accepted, r.reply.reason) for t, r in run.requests if r.reply is not None]
        assert replies == [(0.5, False, "loop_stalled"), (0.6, True, None)]
        stalled = run.first(lambda s: "loop_stalled" in s.reasons)
        assert stalled.status == "disarmed" and stalled.t == pytest.approx(0.5 + TICK_S)
        assert [s.t for s in run.states if "loop_stalled" in s.reasons] == [stalled.t]
        assert run.statuses(0.0, 0.6) == ["disarmed"]
        assert run.first(lambda s: True, from_s=0.6 + TICK_S / 2).status == "armed"
        supervisor = pipeline.supervisor
        assert (supervisor.still_stalls, supervisor.longest_still_stall_s) == (1, 0.31)


def test_a_disarmed_loop_after_a_long_stall_does_not_catch_up() -> None:
    """The loop skips the ticks a stall swallowed (counted) and goes on on its grid, one tick at a
    time; the disarmed pipeline integrates nothing over the gap and commands zero."""
    with LoopRun.start(loopback_config("joystick", task={"enabled": False})) as run:
        clock = run.daemon.clock
        assert isinstance(clock, SimulatedClock)
        stall_s = 60.4 * TICK_S  # ~300 ms
        run.at(0.5, lambda: clock.advance(stall_s))
        run.run(1.0)
        times = np.array([s.t for s in run.states])
        slow = int(np.flatnonzero(np.isclose(times, 0.5))[0])
        assert run.daemon.stats.missed_ticks == 59
        assert times[slow + 1] == pytest.approx(0.5 + stall_s)
        assert np.all(np.diff(times[slow + 2 :]) == pytest.approx(TICK_S, abs=1e-9)), "no burst"
        assert run.statuses() == ["disarmed"]
        assert all(not np.any(s.joint_velocity_command) for s in run.states)
        desired = {s.desired_position_in_world for s in run.states}
        assert len(desired) == 1, "nothing integrated over the gap"


# -- the stale stop's ramp --------------------------------------------------------------------------------


@pytest.fixture
def motive() -> Iterator[FakeMotiveServer]:
    with FakeMotiveServer() as server:
        yield server


def largest_step_rad_s(commands: np.ndarray) -> float:
    """Largest change of any joint's command from one tick to the next [rad/s]."""
    return float(np.max(np.abs(np.diff(commands, axis=0)))) if len(commands) > 1 else 0.0


def test_a_stale_body_stop_ramps_to_exactly_zero_at_the_zero_deadline_without_a_step(
    motive: FakeMotiveServer,
) -> None:
    run = LoopRun.start(MotiveRig.config(motive))
    rig = MotiveRig(motive, run)
    rig.path.velocity_in_world_m_s = np.array([-0.3, 0.2, 0.0])  # fast: the normal stop would be cut
    with run:
        limits = run.daemon.config.inputs.body_age_limits
        stop_deceleration = run.daemon.config.safety.stop_deceleration_rad_s2
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "streaming", False))  # Motive paused
        run.run(1.3)
        last_s = max(t for t, _ in rig.frames_sent if t <= 1.0)
        began = run.first(lambda s: s.status != "armed", from_s=1.0)
        ended = run.first(lambda s: s.status == "disarmed", from_s=began.t)
        assert began.status == "stopping" and began.stop_reason == "body_stale"
        assert "stop_deadline" in began.reasons
        deadline_s = last_s + limits.zero_s
        # From the last armed command (the speed at the stop's start) to exactly zero, by the deadline.
        commands = run.tap.commands(began.t - TICK_S - EPS, ended.t + EPS)
        start = commands[0]
        v0 = float(np.abs(start).max())
        time_to_deadline_s = deadline_s - (began.t - TICK_S)
        assert v0 / time_to_deadline_s > stop_deceleration, "test set-up: the deadline must need more"
        assert v0 / time_to_deadline_s <= DEADLINE_DECELERATION_BOUND_RAD_S2
        assert not np.any(commands[-1]) and np.all(np.any(commands[:-1], axis=1))
        assert ended.t <= deadline_s + EPS, "exactly zero by the zero deadline"
        # A straight line: every command is the start command scaled (the direction kept), every step
        # the ramp's own per-tick decrement, the last one (into zero) no larger.
        scales = np.abs(commands).max(axis=1) / v0
        np.testing.assert_allclose(commands, np.outer(scales, start), atol=1e-12)
        decrement = v0 * TICK_S / time_to_deadline_s
        steps = -np.diff(scales) * v0
        np.testing.assert_allclose(steps[:-1], decrement, rtol=1e-6)
        assert 0.0 < steps[-1] <= decrement * (1 + 1e-6)
        assert largest_step_rad_s(commands) <= decrement * (1 + 1e-6)
        assert largest_step_rad_s(commands) < v0 / 5, "no cut"
        assert all("stop_cut" not in s.reasons for s in run.states) and run.pipeline.stop_cuts == 0
        assert [e.kind for e in run.tap.events if e.t_s == pytest.approx(ended.t)] == ["send", "stop"]


def test_an_operator_stop_keeps_the_normal_stop_deceleration() -> None:
    run = LoopRun.start(loopback_config("joystick", task={"enabled": False}), joystick=ScriptedJoystick)
    joystick = run.joystick
    joystick.override = REST
    with run:
        run.arm_at(0.05)
        run.at(0.1, setter(joystick, "override", X))
        run.command_at(1.0, "stop")
        run.run(1.6)
        began = run.first(lambda s: s.status == "stopping", from_s=1.0)
        ended = run.first(lambda s: s.status == "disarmed", from_s=began.t)
        commands = run.tap.commands(began.t - TICK_S - EPS, ended.t + EPS)
        deceleration = run.daemon.config.safety.stop_deceleration_rad_s2
        # Fast enough that the normal ramp (>= 100 ms) is longer than a deadline stop's 50 ms.
        assert float(np.abs(commands[0]).max()) > 0.2
        assert largest_step_rad_s(commands) == pytest.approx(deceleration * TICK_S, rel=1e-9)
        assert all("stop_deadline" not in s.reasons for s in run.between(began.t, ended.t))


# -- the profile, through the real limiter ------------------------------------------------------------------


_GEN3 = RobotModel("gen3")
_START = _GEN3.start_joint_positions_rad
_POSE, _JACOBIAN = _GEN3.effector_pose_and_jacobian(_START)


def _limits(rate_hz: float) -> OutputLimits:
    config = loopback_config("joystick", loop={"rate_hz": rate_hz})
    return OutputLimits.from_config(config, _GEN3)


def _stop(
    limits: OutputLimits, start: np.ndarray, rate_hz: float, deadline_s: float
) -> tuple[np.ndarray, list[tuple[str, ...]]]:
    """A stop from ``start`` [rad/s] at ``rate_hz``, the zero deadline ``deadline_s`` after the last
    command before it; returns every command (``start`` first) up to one tick past the deadline."""
    h = 1.0 / rate_hz
    commands, reasons = [start], []
    k = 1
    while (k - 1) * h <= deadline_s + EPS:
        out = limit_command(
            np.zeros(limits.joint_count), commands[-1], h, _START, _JACOBIAN, _POSE.position, True,
            limits, lambda q: _GEN3.effector_pose_and_jacobian(q)[1], deadline_s - k * h,
        )  # fmt: skip
        commands.append(out.joint_velocities_rad_s)
        reasons.append(out.reasons)
        k += 1
    return np.array(commands), reasons


def _start_command(direction: list[float], fraction: float, limits: OutputLimits) -> np.ndarray:
    """``direction`` scaled to ``fraction`` of the largest speed the caps allow in that direction."""
    unit = np.array(direction)
    scale, _ = speed_cap_scale(unit / np.abs(unit).max() * 1e3, _JACOBIAN, limits)
    return np.asarray(unit / np.abs(unit).max() * 1e3 * scale * fraction)


directions = st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7).filter(lambda v: max(map(abs, v)) > 0.05)


RATES_HZ = (50.0, 100.0, 200.0, 250.0, 500.0, 1000.0)


@settings(max_examples=150, deadline=None)
@given(
    direction=directions,
    fraction=st.floats(0.0, 1.0),
    rate_hz=st.sampled_from(RATES_HZ),
    extra_s=st.floats(1e-3, 0.3),
)
def test_the_stop_profile_is_monotone_meets_the_deadline_within_the_bound(
    direction: list[float], fraction: float, rate_hz: float, extra_s: float
) -> None:
    """Any speed at the stop's start (within the caps), any tick rate, a deadline the bound can meet
    (``extra_s`` beyond the shortest, ``max|v0| / a_max``)."""
    limits = _limits(rate_hz)
    h = 1.0 / rate_hz
    start = _start_command(direction, fraction, limits)
    v0 = float(np.abs(start).max())
    deadline_s = v0 / limits.deadline_deceleration_rad_s2 + extra_s
    commands, _ = _stop(limits, start, rate_hz, deadline_s)
    speeds = np.abs(commands).max(axis=1)
    # Monotone, joint by joint, never through zero, and along the start direction.
    assert np.all(np.abs(commands[1:]) <= np.abs(commands[:-1]) + 1e-15)
    assert np.all(commands * np.sign(start) >= 0.0)
    if v0 > 0.0:
        np.testing.assert_allclose(commands, np.outer(speeds / v0, start), atol=1e-12)
    # Within the bound, and never gentler than the normal stop (until zero).
    a_s, a_max = limits.stop_deceleration_rad_s2, limits.deadline_deceleration_rad_s2
    drops = -np.diff(speeds)
    assert np.all(drops <= max(a_s, a_max) * h * (1 + 1e-6))
    assert np.all((drops >= a_s * h * (1 - 1e-9)) | (speeds[1:] == 0.0))
    # The needed deceleration is within the bound here: exactly zero by the deadline (ticks at k h).
    assert v0 / deadline_s <= a_max
    due = math.ceil(deadline_s / h - 1e-9)
    assert not np.any(commands[due]), f"not zero at the deadline tick {due}"
    # A straight line to the deadline when it needs more than the normal stop: equal steps.
    if v0 / deadline_s > a_s * (1 + 1e-6):
        moving = drops[: due - 1]
        np.testing.assert_allclose(moving, v0 * h / deadline_s, rtol=1e-6)
        assert drops[due - 1] <= v0 * h / deadline_s * (1 + 1e-6)


@settings(max_examples=40, deadline=None)
@given(direction=directions, rate_hz=st.sampled_from(RATES_HZ), share=st.floats(0.1, 0.9))
def test_a_deadline_beyond_the_bound_ramps_at_the_bound_then_cuts(
    direction: list[float], rate_hz: float, share: float
) -> None:
    """At the caps, with only ``share`` of the time the bound needs left, the ramp runs at the bound;
    what is left at the deadline is what the pipeline cuts (``stop_cut``, the last resort)."""
    limits = _limits(rate_hz)
    h = 1.0 / rate_hz
    start = _start_command(direction, 1.0, limits)
    v0 = float(np.abs(start).max())
    a_max = limits.deadline_deceleration_rad_s2
    deadline_s = share * v0 / a_max
    commands, reasons = _stop(limits, start, rate_hz, deadline_s)
    speeds = np.abs(commands).max(axis=1)
    before = [i for i in range(1, len(speeds)) if (i - 1) * h < deadline_s and speeds[i] > 0.0]
    for i in before:
        assert speeds[i - 1] - speeds[i] == pytest.approx(a_max * h, rel=1e-6)
        assert "stop_deadline" in reasons[i - 1]
    due = math.ceil(deadline_s / h - 1e-9)
    left = float(speeds[due]) if due < len(speeds) else 0.0
    assert left == pytest.approx(max(v0 - a_max * h * due, 0.0), abs=1e-12)
