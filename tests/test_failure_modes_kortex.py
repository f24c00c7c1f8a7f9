"""Failure modes of the Kinova arm over Kortex, against a stand-in that behaves like the real runtime.

Issue 8, items 10-13, and the contract the stand-in keeps with Kinova's ``kortex_api``:

- the ``SessionManager``'s keep-alive thread (a ``KeepAlive`` after more than 150 ms without a
  request) hides a stalled control loop from the robot's ``connection_inactivity_timeout``: the
  daemon's own loop watchdog stops that one, while the arm's timeout stops a frozen process;
- the transports open IPv4 sockets only, and the config refuses anything else first;
- an arm in fault refuses speed commands (``KServerException`` ERROR_DEVICE / ROBOT_IN_FAULT), so
  ``open()`` reads the state first and sends ``Stop()`` alone;
- the RPC timeout has a floor a round trip can meet; the install hint names every missing piece.

Time is a fake clock stepped 10 ms at a time; after each step ``StandinGen3.settle`` lets the
keep-alive threads act at that instant, as they would in a running process.
"""

from __future__ import annotations

import math
import socket
import threading
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from kit.kortex_standin import (
    ERROR_DEVICE,
    KEEP_ALIVE_INTERVAL_S,
    KEEP_ALIVE_POLL_S,
    KEEP_ALIVE_TIMEOUT_MS,
    SUB_ERROR_ROBOT_IN_FAULT,
    KServerException,
    StandinGen3,
)
from kit.realtime import wait_until
from pydantic import ValidationError

from adapters.base import AdapterInitError, AdapterOperationError, RobotDescription
from adapters.kinova.config import KortexRobotConfig
from adapters.kinova.kortex_robot import KortexRobot
from adapters.kinova.kortex_session import (
    ARM_IN_FAULT,
    KORTEX_REQUIREMENTS,
    error_text,
    missing_kortex_pieces,
)
from adapters.registry import AdapterContext
from daemon.clock import SimulatedClock
from daemon.config.loader import ConfigError, parse_config
from daemon.decide.watchdog import THREAD_NAME, LoopWatchdog

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # loop and watchdog threads against the Kortex stand-in

STEP_S = 0.010  # one control tick at 100 Hz
GEN3 = RobotDescription(
    name="gen3",
    lower_limits_rad=np.array([-math.inf, -2.24, -math.inf, -2.57, -math.inf, -2.09, -math.inf]),
    upper_limits_rad=np.array([math.inf, 2.24, math.inf, 2.57, math.inf, 2.09, math.inf]),
    velocity_limits_rad_s=np.array([1.3963] * 4 + [1.2218] * 3),
    start_joint_positions_rad=np.zeros(7),
)
SPEEDS_RAD_S = np.array([0.1, -0.2, 0.3, 0.0, 0.2, -0.1, 0.3])
ARM_TIMEOUT_S = 0.5  # connection_inactivity_timeout_ms, the config's default
LOOP_WATCHDOG_TIMEOUT_S = 0.1  # safety.watchdog_timeout_s, the daemon's default


@pytest.fixture
def clock() -> SimulatedClock:
    return SimulatedClock(start_s=100.0)


@pytest.fixture
def arm(clock: SimulatedClock) -> StandinGen3:
    return StandinGen3(now_s=clock.now)


@pytest.fixture
def robot(clock: SimulatedClock, arm: StandinGen3) -> Iterator[KortexRobot]:
    robot = make(clock, arm)
    yield robot
    robot.close()


def make(clock: SimulatedClock, arm: StandinGen3, **settings: object) -> KortexRobot:
    config = KortexRobotConfig.model_validate(settings)
    return KortexRobot(config, AdapterContext(now_s=clock.now, robot=GEN3), arm.modules())


def run_for(
    clock: SimulatedClock, arm: StandinGen3, duration_s: float, tick: Callable[[], None] | None = None
) -> None:
    """A running process for ``duration_s``: 10 ms steps, the loop's ``tick`` (if it still ticks) at
    each, and the keep-alive threads given their turn at each instant."""
    for _ in range(round(duration_s / STEP_S)):
        clock.advance(STEP_S)
        if tick is not None:
            tick()
        arm.settle()


def servo_tick(robot: KortexRobot, clock: SimulatedClock) -> Callable[[], None]:
    def tick() -> None:
        robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
        robot.read_feedback(clock.now())

    return tick


def moving_as_commanded(arm: StandinGen3) -> bool:
    arm.update()
    return bool(np.allclose(arm.speeds_deg_s, np.degrees(SPEEDS_RAD_S), rtol=1e-6))


def still(arm: StandinGen3) -> bool:
    arm.update()
    return arm.speeds_deg_s == [0.0] * 7


# -- the keep-alive thread (the stand-in's contract with SessionManager) ------------------------


def test_each_session_sends_keep_alive_after_150ms_without_a_request(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    run_for(clock, arm, 0.5, servo_tick(robot, clock))
    assert arm.keep_alives == [], "a streaming loop keeps both connections busy: no keep-alive"

    last_request_s = {  # commands go over TCP (at 40 Hz at most), feedback over UDP
        "tcp": arm.named("SendJointSpeedsCommand")[-1].time_s,
        "udp": arm.named("RefreshFeedback")[-1].time_s,
    }
    run_for(clock, arm, 1.0)  # the loop is silent, the process runs
    for channel in ("tcp", "udp"):
        times_s = arm.keep_alive_times(channel)
        gaps_s = np.diff([last_request_s[channel], *times_s])
        assert len(times_s) >= 6, channel
        # More than 150 ms after the last request, at the thread's next look (every 10 ms).
        assert np.all(gaps_s > KEEP_ALIVE_INTERVAL_S - 1e-9), channel
        assert np.all(gaps_s <= KEEP_ALIVE_INTERVAL_S + KEEP_ALIVE_POLL_S + 1e-9), channel
    assert {call.timeout_ms for call in arm.keep_alives} == {KEEP_ALIVE_TIMEOUT_MS}

    robot.close()  # the threads end with their sessions
    sent = len(arm.keep_alives)
    clock.advance(1.0)
    arm.settle()
    assert len(arm.keep_alives) == sent


# -- item 11: a stalled loop against a frozen process ------------------------------------------


def test_a_silent_loop_does_not_trip_the_arms_timeout(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    """The hazard: the loop stops talking, the process lives, and the arm goes on moving."""
    robot.open()
    run_for(clock, arm, 0.2, servo_tick(robot, clock))
    assert moving_as_commanded(arm)
    stalled_from_s = clock.now()
    run_for(clock, arm, 2.5 * ARM_TIMEOUT_S)
    assert moving_as_commanded(arm), "the keep-alive hid the stalled loop from the arm"
    assert arm.watchdog_stops == 0
    assert [t for t in arm.keep_alive_times("tcp") if t > stalled_from_s]


class WatchdogClock:
    """The loop watchdog's clock: the fake clock, counting the watchdog thread's reads of each
    instant so that a test can wait for one of its checks to have run to its end."""

    def __init__(self, clock: SimulatedClock) -> None:
        self.clock = clock
        self._lock = threading.Lock()
        self._instant_s: float | None = None
        self._reads = 0

    def __call__(self) -> float:
        now_s = self.clock.now()
        if threading.current_thread().name == THREAD_NAME:
            with self._lock:
                if now_s != self._instant_s:
                    self._instant_s, self._reads = now_s, 0
                self._reads += 1
        return now_s

    def wait_for_a_check(self) -> None:
        """Two reads of this instant: the check that made the first (its ``on_expire`` too) is over."""

        def checked() -> bool:
            with self._lock:
                return self._instant_s == self.clock.now() and self._reads >= 2

        wait_until(checked, "a watchdog check at this instant", poll_s=0.0002)


def test_a_stalled_loop_is_stopped_by_the_daemons_watchdog(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    """The loop hangs inside a robot call; the process (and its keep-alive thread) runs on. The
    arm's own timeout never fires: the daemon's watchdog thread stops the arm, while the loop is
    still blocked."""
    robot.open()
    watchdog_clock = WatchdogClock(clock)
    watchdog = LoopWatchdog(
        LOOP_WATCHDOG_TIMEOUT_S, lambda _stall_s: robot.stop(), now_s=watchdog_clock, poll_s=0.001
    )
    servo = servo_tick(robot, clock)

    def tick() -> None:
        watchdog.kick()
        servo()

    stuck_loop = threading.Thread(target=tick, name="stalled-loop")
    release = threading.Event()
    watchdog.start()
    try:
        run_for(clock, arm, 0.2, tick)
        assert moving_as_commanded(arm)
        release = arm.block("RefreshFeedback")
        stops_before = len(arm.named("Stop"))
        refreshes = len(arm.named("RefreshFeedback"))
        stuck_loop.start()  # its tick kicks, commands, then hangs reading the feedback
        wait_until(lambda: len(arm.named("RefreshFeedback")) > refreshes, "the loop in RefreshFeedback")
        stalled_from_s = clock.now()

        for _ in range(round(2 * ARM_TIMEOUT_S / STEP_S)):
            clock.advance(STEP_S)
            arm.settle()
            watchdog_clock.wait_for_a_check()
            if watchdog.expirations:
                break
        assert watchdog.expirations == 1
        assert watchdog.last_stall_s is not None
        assert LOOP_WATCHDOG_TIMEOUT_S < watchdog.last_stall_s <= LOOP_WATCHDOG_TIMEOUT_S + STEP_S + 1e-9
        assert stuck_loop.is_alive(), "the stop came while the loop was still blocked"
        assert len(arm.named("Stop")) == stops_before + 1
        assert arm.sent_speeds()[-1] == [(i, 0.0) for i in range(7)]
        assert still(arm)

        run_for(clock, arm, 2 * ARM_TIMEOUT_S)  # the loop stays stuck well past the arm's timeout
        assert stuck_loop.is_alive()
        assert arm.watchdog_stops == 0, "the arm's timeout saw keep-alives, not the stall"
        assert [t for t in arm.keep_alive_times("tcp") if t > stalled_from_s + ARM_TIMEOUT_S]
    finally:
        release.set()
        if stuck_loop.ident is not None:
            stuck_loop.join(timeout=5.0)
        watchdog.stop()
    assert not stuck_loop.is_alive()


def test_a_frozen_process_is_stopped_by_the_arm(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    """Nothing of the process runs (its keep-alive thread, its loop and its watchdog thread are
    all silent): the arm stops the motion connection_inactivity_timeout after the last request."""
    robot.open()
    run_for(clock, arm, 0.2, servo_tick(robot, clock))
    last_request_s = arm.named("SendJointSpeedsCommand")[-1].time_s
    robot.send_joint_velocities(2 * SPEEDS_RAD_S, clock.now())  # pending: inside the 40 Hz interval
    assert arm.named("SendJointSpeedsCommand")[-1].time_s == last_request_s
    arm.suspend_keep_alive()
    arm.update()
    frozen_from_s, positions_deg = clock.now(), list(arm.positions_deg)
    stops_before = len(arm.named("Stop"))

    run_for(clock, arm, last_request_s + ARM_TIMEOUT_S - STEP_S - clock.now())
    assert moving_as_commanded(arm) and arm.watchdog_stops == 0
    run_for(clock, arm, 2 * STEP_S)
    assert still(arm) and arm.watchdog_stops == 1
    # The arm moved until exactly its timeout, then stopped by itself: no Stop() came from us.
    moved_s = last_request_s + ARM_TIMEOUT_S - frozen_from_s
    expected_deg = np.array(positions_deg) + np.degrees(SPEEDS_RAD_S) * moved_s
    np.testing.assert_allclose(arm.positions_deg, expected_deg, atol=1e-9)
    assert len(arm.named("Stop")) == stops_before
    assert not [t for t in arm.keep_alive_times("tcp") if t > frozen_from_s]

    # The process thaws. The command left pending before the freeze missed its instant: it is
    # dropped, not sent late (it would restart the arm that has just stopped).
    arm.resume_keep_alive()
    sent = len(arm.sent_speeds())
    assert np.all(robot.read_feedback(clock.now()).velocities_rad_s == 0.0)
    assert len(arm.sent_speeds()) == sent and robot.commands_expired == 1
    assert still(arm)


# -- item 12: IPv4 only --------------------------------------------------------------------------


@pytest.mark.parametrize("address", ["fe80::1", "::1", "2001:db8::10"])
def test_the_transports_refuse_ipv6_as_kortexs_do(arm: StandinGen3, address: str) -> None:
    modules = arm.modules()
    for transport, port in ((modules.TCPTransport(), 10000), (modules.UDPTransport(), 10001)):
        with pytest.raises(socket.gaierror, match="Address family"):
            transport.connect(address, port)
    assert arm.connected == {}
    modules.TCPTransport().connect("192.168.1.10", 10000)
    assert arm.connected == {"tcp": ("192.168.1.10", 10000)}


@pytest.mark.parametrize("address", ["fe80::1", "::ffff:192.168.1.10", "robot.local", "192.168.1.256"])
def test_the_config_refuses_anything_but_an_ipv4_address(address: str) -> None:
    with pytest.raises(ConfigError) as raised:
        parse_config({"robot": {"model": "gen3", "adapter": {"kind": "kortex", "ip_address": address}}})
    message = str(raised.value)
    assert f"robot.adapter.ip_address = {address!r}: must be an IPv4 address like 192.168.1.10" in message
    assert "IPv4 sockets only" in message


def test_an_ipv6_address_that_got_past_the_config_fails_at_connect(
    clock: SimulatedClock, arm: StandinGen3
) -> None:
    """What the config check spares: the runtime's own error at the first connect."""
    config = KortexRobotConfig.model_construct(ip_address="fe80::1")
    robot = KortexRobot(config, AdapterContext(now_s=clock.now, robot=GEN3), arm.modules())
    with pytest.raises(AdapterInitError, match=r"cannot open the robot at fe80::1: gaierror"):
        robot.open()
    assert arm.connected == {} and arm.sessions == {}


# -- item 13: an arm in fault, and the RPC timeout -----------------------------------------------


def test_a_speed_command_in_fault_is_refused_as_the_real_base_does(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    arm.inject_fault()
    clock.advance(1.0)
    with pytest.raises(AdapterOperationError) as raised:
        robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
    refusal = raised.value.__cause__
    assert isinstance(refusal, KServerException)
    assert (refusal.get_error_code(), refusal.get_error_sub_code()) == (
        ERROR_DEVICE,
        SUB_ERROR_ROBOT_IN_FAULT,
    )
    assert str(refusal).startswith("Server error name=ERROR_DEVICE, sub name=ROBOT_IN_FAULT => ")
    message = str(raised.value)
    assert "sub name=ROBOT_IN_FAULT" in message and ARM_IN_FAULT in message
    assert still(arm)
    stops = len(arm.named("Stop"))
    robot.stop()  # the zero speeds are refused (the arm in fault is still), Stop() goes: no failure
    assert len(arm.named("Stop")) == stops + 1
    assert still(arm)


def test_opening_an_arm_in_fault_sends_stop_alone_and_names_the_web_app(
    robot: KortexRobot, arm: StandinGen3
) -> None:
    arm.inject_fault()
    with pytest.raises(AdapterInitError) as raised:
        robot.open()
    message = str(raised.value)
    assert "arm in fault: clear it in Kinova's Web App" in message
    assert "cannot stop the arm" not in message
    names = arm.call_names()
    robot_calls = [
        name for name in names if name[0].isupper() and name not in ("BaseClient", "BaseCyclicClient")
    ]
    assert robot_calls == ["GetArmState", "Stop"], "the state first, then Stop() alone"
    assert arm.connected == {} and arm.sessions == {}

    arm.clear_fault()  # cleared in the Web App: the next start opens
    robot.open()
    assert arm.servoing_mode == 2
    assert arm.sent_speeds()[-1] == [(i, 0.0) for i in range(7)]


def test_the_rpc_timeout_has_a_floor_a_round_trip_can_meet(clock: SimulatedClock, arm: StandinGen3) -> None:
    for too_short_ms in (5, 49):
        with pytest.raises(ConfigError, match=r"rpc_timeout_ms = \d+: .*allowed: 50 <= value <= 2000"):
            parse_config(
                {"robot": {"model": "gen3", "adapter": {"kind": "kortex", "rpc_timeout_ms": too_short_ms}}}
            )
        with pytest.raises(ValidationError):
            KortexRobotConfig.model_validate({"rpc_timeout_ms": too_short_ms})
    robot = make(clock, arm, rpc_timeout_ms=50)
    with robot:
        robot.read_feedback(clock.now())
    control = {"SendJointSpeedsCommand", "Stop", "RefreshFeedback", "SetServoingMode", "GetArmState"}
    assert {call.timeout_ms for call in arm.calls if call.name in control} == {50}


# -- item 10: what kortex_api needs ------------------------------------------------------------


def test_the_install_hint_names_every_missing_piece() -> None:
    nothing = {"kortex_api": None, "protobuf": None, "deprecated": None}
    assert missing_kortex_pieces(nothing.get) == [
        "kortex_api (Kinova's wheel)",
        "protobuf==3.20.3",
        "deprecated==1.2.7",
    ]
    too_new = {"kortex_api": "2.6.0", "protobuf": "5.29.3", "deprecated": None}
    assert missing_kortex_pieces(too_new.get) == [
        "protobuf==3.20.3 (protobuf 5.29.3 is installed: kortex_api needs 3.20.x)",
        "deprecated==1.2.7",
    ]
    complete = {"kortex_api": "2.6.0", "protobuf": "3.20.3", "deprecated": "1.2.7"}
    assert missing_kortex_pieces(complete.get) == []


def test_the_kinova_extra_installs_what_the_hint_names() -> None:
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    extra = pyproject["project"]["optional-dependencies"]["kinova"]
    assert extra == [f"{name}=={version}" for name, version in KORTEX_REQUIREMENTS.items()]


class _UnnamedCodeError(KServerException):
    """A server error whose ``str()`` fails, as the runtime's can on a code it has no name for."""

    def __str__(self) -> str:
        raise ValueError("unknown enum value")


def test_a_kortex_error_is_described_even_when_its_str_fails() -> None:
    in_fault = KServerException("refused", ERROR_DEVICE, SUB_ERROR_ROBOT_IN_FAULT)
    assert error_text(in_fault) == (
        "KServerException: Server error name=ERROR_DEVICE, sub name=ROBOT_IN_FAULT => refused "
        f"({ARM_IN_FAULT})"
    )
    unnamed = _UnnamedCodeError("?", ERROR_DEVICE, 99)
    assert error_text(unnamed) == "_UnnamedCodeError: error code 3, sub-error code 99"
