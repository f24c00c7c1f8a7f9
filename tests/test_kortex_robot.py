"""The Kortex robot adapter against the Kortex stand-in (``kortex_api`` itself is not installed)."""

from __future__ import annotations

import asyncio
import gc
import importlib.util
import math
import struct
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.kortex_standin import ARMSTATE_IN_FAULT, StandinGen3
from kit.realtime import wait_until
from pydantic import ValidationError

from adapters.base import (
    AdapterInitError,
    AdapterOperationError,
    AdapterUnavailable,
    RobotAdapter,
    RobotDescription,
)
from adapters.kinova.config import KortexRobotConfig
from adapters.kinova.kortex_robot import InvalidCommandError, KortexRobot, create, wrap_angles_rad
from adapters.registry import AdapterContext
from daemon.clock import SimulatedClock

pytestmark = pytest.mark.realtime  # the keep-alive threads, waited for in wall time at every step

INF = math.inf
# Gen3 7-DOF limits from the project's robot facts: continuous joints have infinite limits.
GEN3 = RobotDescription(
    name="gen3",
    lower_limits_rad=np.array([-INF, -2.24, -INF, -2.57, -INF, -2.09, -INF]),
    upper_limits_rad=np.array([INF, 2.24, INF, 2.57, INF, 2.09, INF]),
    velocity_limits_rad_s=np.array([1.3963] * 4 + [1.2218] * 3),
    start_joint_positions_rad=np.zeros(7),
)
SPEEDS_RAD_S = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.6, 0.7])
CONTROL_CALLS = ("SendJointSpeedsCommand", "Stop", "RefreshFeedback", "SetServoingMode", "GetArmState")


def make(clock: SimulatedClock, arm: StandinGen3, **settings_: object) -> KortexRobot:
    context = AdapterContext(now_s=clock.now, robot=GEN3)
    return KortexRobot(KortexRobotConfig.model_validate(settings_), context, arm.modules())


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
    robot.close()  # ends the stand-in's keep-alive threads with their sessions


def calls_since(arm: StandinGen3, start: int) -> list[str]:
    return arm.call_names()[start:]


def assert_stopped_after(arm: StandinGen3, start: int) -> None:
    """Zero speeds for every joint, then Stop(), among the calls from index ``start``."""
    names = calls_since(arm, start)
    zero_index = next(
        i
        for i, call in enumerate(arm.calls[start:])
        if call.name == "SendJointSpeedsCommand" and all(value == 0.0 for _, value, _ in call.args)
    )
    assert [joint_id for joint_id, _, _ in arm.calls[start + zero_index].args] == list(range(7))
    assert "Stop" in names[zero_index + 1 :]
    assert arm.speeds_deg_s == [0.0] * 7


# -- without kortex_api --------------------------------------------------------------------------


@pytest.mark.skipif(importlib.util.find_spec("kortex_api") is not None, reason="kortex_api is installed")
def test_missing_kortex_api_gives_install_instructions(clock: SimulatedClock) -> None:
    assert "kortex_api" not in sys.modules  # importing the adapter did not need it
    context = AdapterContext(now_s=clock.now, robot=GEN3)
    with pytest.raises(AdapterUnavailable) as raised:
        create(KortexRobotConfig.model_validate({}), context)
    message = str(raised.value)
    assert raised.value.adapter == "kortex"
    assert "--no-deps" in message and "artifact server" in message and "'.[kinova]'" in message
    # Every missing piece is named, not only the first import that failed.
    assert "missing: kortex_api" in message
    assert "protobuf==3.20.3" in message and "deprecated==1.2.7" in message
    with pytest.raises(AdapterUnavailable):
        KortexRobot(KortexRobotConfig.model_validate({}), context).open()


def test_factory_refuses_a_jaco(clock: SimulatedClock) -> None:
    jaco = RobotDescription("jaco2", np.zeros(6), np.ones(6), np.ones(6), np.zeros(6))
    with pytest.raises(AdapterInitError, match="not a Kortex arm"):
        create(KortexRobotConfig.model_validate({}), AdapterContext(now_s=clock.now, robot=jaco))


# -- set-up --------------------------------------------------------------------------------------


def test_open_connects_both_sessions_in_single_level_servoing(robot: KortexRobot, arm: StandinGen3) -> None:
    assert isinstance(robot, RobotAdapter)
    robot.open()
    assert arm.named("tcp.connect")[0].args == ("192.168.1.10", 10000)
    assert arm.named("udp.connect")[0].args == ("192.168.1.10", 10001)
    for channel in ("tcp", "udp"):
        info = arm.named(f"{channel}.CreateSession")[0].args
        assert info["connection_inactivity_timeout"] == 500
        assert info["username"] == "admin" and info["password"] == "admin"
    assert arm.named("BaseClient")[0].args == "tcp"
    assert arm.named("BaseCyclicClient")[0].args == "udp"
    assert arm.servoing_mode == 2  # SINGLE_LEVEL_SERVOING
    assert_stopped_after(arm, 0)  # a previous client's last speed would still hold
    assert all(call.timeout_ms == 100 for call in arm.calls if call.name in CONTROL_CALLS)
    robot.open()  # already open: nothing new
    assert len(arm.named("tcp.connect")) == 1


def test_open_refuses_a_joint_count_mismatch_and_cleans_up(clock: SimulatedClock) -> None:
    arm = StandinGen3(now_s=clock.now, joint_count=6)
    robot = make(clock, arm)
    with pytest.raises(AdapterInitError, match="6 joints"):
        robot.open()
    assert arm.connected == {} and arm.sessions == {}


def test_open_wraps_a_connection_failure(robot: KortexRobot, arm: StandinGen3) -> None:
    arm.fail("udp.connect")
    with pytest.raises(AdapterInitError, match=r"192\.168\.1\.10"):
        robot.open()
    assert arm.connected == {}
    with pytest.raises(AdapterOperationError, match="not open"):
        robot.read_feedback(0.0)


# -- units ---------------------------------------------------------------------------------------


def test_commands_are_deg_per_s_for_every_joint(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    clock.advance(1.0)
    robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
    sent = arm.sent_speeds()[-1]
    assert [joint_id for joint_id, _ in sent] == list(range(7))
    np.testing.assert_allclose([value for _, value in sent], np.degrees(SPEEDS_RAD_S), rtol=1e-6)
    assert all(duration == 0 for _, _, duration in arm.named("SendJointSpeedsCommand")[-1].args)

    clock.advance(1.0)
    robot.send_joint_velocities(np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0]), clock.now())
    sent = arm.sent_speeds()[-1]
    assert len(sent) == 7 and sent[3][1] == pytest.approx(math.degrees(0.1), rel=1e-6)


def test_feedback_is_rad_wrapped_to_the_model(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    arm.positions_deg = [0.0, 350.0, 180.0, 270.0, 10.0, 90.0, 359.5]
    robot.open()
    feedback = robot.read_feedback(clock.now())
    expected_deg = [0.0, -10.0, 180.0, -90.0, 10.0, 90.0, -0.5]
    np.testing.assert_allclose(feedback.positions_rad, np.radians(expected_deg), atol=1e-6)
    assert feedback.receive_time_s == clock.now() and feedback.fault is None

    # Stream 0.1 rad/s on joint_1 for 0.5 s: velocity in rad/s, position advanced by 0.05 rad.
    command = np.array([0.1, 0, 0, 0, 0, 0, 0.0])
    for _ in range(100):
        robot.send_joint_velocities(command, clock.now())
        clock.advance(0.005)
        feedback = robot.read_feedback(clock.now())
    assert feedback.velocities_rad_s[0] == pytest.approx(0.1, rel=1e-6)
    assert feedback.positions_rad[0] == pytest.approx(0.05, abs=1e-5)


@given(angle=st.floats(-50.0, 50.0), center=st.floats(-3.0, 3.0))
def test_wrap_keeps_the_angle_in_its_window(angle: float, center: float) -> None:
    wrapped = float(wrap_angles_rad(np.array([angle]), np.array([center]))[0])
    assert center - math.pi - 1e-9 < wrapped <= center + math.pi + 1e-9
    assert math.cos(wrapped) == pytest.approx(math.cos(angle), abs=1e-9)
    assert math.sin(wrapped) == pytest.approx(math.sin(angle), abs=1e-9)


# -- 40 Hz ---------------------------------------------------------------------------------------


def command_for(index: int) -> np.ndarray:
    return np.array([index * 1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def index_of(sent: list[tuple[int, float]]) -> int:
    return round(math.radians(sent[0][1]) / 1e-3)


def test_a_1khz_stream_goes_out_at_40hz_newest_first(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    clock.advance(1.0)
    start_s, before = clock.now(), len(arm.named("SendJointSpeedsCommand"))
    for k in range(2000):
        robot.send_joint_velocities(command_for(k), clock.now())
        clock.advance(0.001)
    sends = arm.named("SendJointSpeedsCommand")[before:]
    times_s = np.array([call.time_s for call in sends]) - start_s
    assert 39 <= np.count_nonzero(times_s < 1.0) <= 40
    assert np.all(np.diff(times_s) >= 0.025 - 1e-9)
    for call, time_s in zip(sends, times_s, strict=True):  # each is the command of its instant
        assert index_of([(i, v) for i, v, _ in call.args]) == round(time_s * 1000.0)


def test_the_newest_pending_command_goes_out_at_the_next_allowed_instant(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    t0 = clock.now() + 1.0
    before = len(arm.sent_speeds())
    robot.send_joint_velocities(command_for(1), t0)
    robot.send_joint_velocities(command_for(2), t0 + 0.010)
    robot.send_joint_velocities(command_for(3), t0 + 0.020)
    robot.read_feedback(t0 + 0.024)
    assert [index_of(s) for s in arm.sent_speeds()[before:]] == [1]
    robot.read_feedback(t0 + 0.025)
    robot.read_feedback(t0 + 0.100)  # nothing left: no backlog, no repeat
    assert [index_of(s) for s in arm.sent_speeds()[before:]] == [1, 3]


def test_a_command_that_missed_its_instant_is_dropped(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    """Nothing asked for the pending command within an interval of its instant (a stall): it is
    never sent late, and the next command goes out fresh."""
    robot.open()
    t0 = clock.now() + 1.0
    before = len(arm.sent_speeds())
    robot.send_joint_velocities(command_for(1), t0)
    robot.send_joint_velocities(command_for(2), t0 + 0.010)  # due at t0 + 0.025
    robot.read_feedback(t0 + 0.045)  # 20 ms late: still its turn
    robot.send_joint_velocities(command_for(3), t0 + 0.060)  # due at t0 + 0.070
    robot.read_feedback(t0 + 0.101)  # 31 ms late: dropped
    assert [index_of(s) for s in arm.sent_speeds()[before:]] == [1, 2]
    assert robot.commands_expired == 1
    robot.send_joint_velocities(command_for(4), t0 + 0.102)
    assert [index_of(s) for s in arm.sent_speeds()[before:]] == [1, 2, 4]


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(events=st.lists(st.tuples(st.floats(0.0, 0.04), st.booleans()), min_size=1, max_size=120))
def test_throttle_invariants(events: list[tuple[float, bool]]) -> None:
    clock = SimulatedClock()
    arm = StandinGen3(now_s=clock.now)
    robot = make(clock, arm)
    robot.open()
    before = len(arm.calls)
    submitted: list[tuple[float, int]] = []
    for index, (dt_s, is_command) in enumerate(events):
        clock.advance(dt_s)
        if is_command:
            submitted.append((len(arm.calls), index))  # position in the call record
            robot.send_joint_velocities(command_for(index), clock.now())
        else:
            robot.read_feedback(clock.now())
    sends = [
        (j, call) for j, call in enumerate(arm.calls) if j >= before and call.name == "SendJointSpeedsCommand"
    ]
    assert np.all(np.diff([call.time_s for _, call in sends]) >= 0.025 - 1e-9)
    sent_indices = [index_of([(i, v) for i, v, _ in call.args]) for _, call in sends]
    assert len(set(sent_indices)) == len(sent_indices)  # nothing goes out twice
    for (j, _), index in zip(sends, sent_indices, strict=True):
        assert index == max(i for position, i in submitted if position <= j)  # the newest, always
    robot.close()  # ends the stand-in's keep-alive threads (sixty examples would leave 120 of them)


# -- stop on every exit path ---------------------------------------------------------------------


def test_close_stops_then_closes_sessions_idempotently(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    clock.advance(1.0)
    robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
    start = len(arm.calls)
    robot.close()
    assert calls_since(arm, start) == [
        "SendJointSpeedsCommand",
        "Stop",
        "udp.CloseSession",
        "udp.disconnect",
        "tcp.CloseSession",
        "tcp.disconnect",
    ]
    assert_stopped_after(arm, start)
    robot.close()
    robot.stop()  # closed: nothing to talk to, no error
    assert len(arm.calls) == start + 6
    with pytest.raises(AdapterOperationError, match="not open"):
        robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())


def test_an_exception_inside_with_stops_the_arm(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    with pytest.raises(RuntimeError, match="boom"), robot:
        clock.advance(1.0)
        robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
        start = len(arm.calls)
        raise RuntimeError("boom")
    assert_stopped_after(arm, start)
    assert arm.connected == {}


def test_task_cancellation_stops_the_arm(robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock) -> None:
    async def servo() -> None:
        with robot:
            while True:
                robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
                robot.read_feedback(clock.now())
                clock.advance(0.005)
                await asyncio.sleep(0)

    async def main() -> None:
        task = asyncio.create_task(servo())
        for _ in range(50):
            await asyncio.sleep(0)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
    moving = [
        i for i, call in enumerate(arm.calls) if call.name == "SendJointSpeedsCommand" and call.args[0][1]
    ]
    assert moving  # it did move before the cancellation
    assert_stopped_after(arm, moving[-1] + 1)
    assert arm.connected == {}


def test_a_dropped_robot_still_stops_the_arm(clock: SimulatedClock, arm: StandinGen3) -> None:
    robot = make(clock, arm)
    robot.open()
    clock.advance(1.0)
    robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
    start = len(arm.calls)
    del robot
    gc.collect()
    assert_stopped_after(arm, start)
    assert arm.connected == {}


def test_stop_attempts_both_calls_and_reports_failure(robot: KortexRobot, arm: StandinGen3) -> None:
    robot.open()
    arm.fail("SendJointSpeedsCommand", times=1)
    start = len(arm.calls)
    with pytest.raises(AdapterOperationError, match="zero joint speeds"):
        robot.stop()
    assert calls_since(arm, start) == ["SendJointSpeedsCommand", "Stop"]


def test_close_goes_on_after_failures(robot: KortexRobot, arm: StandinGen3) -> None:
    robot.open()
    arm.fail("Stop")
    arm.fail("tcp.CloseSession")
    robot.close()
    assert arm.connected == {}


def test_close_is_bounded_when_a_disconnect_hangs(clock: SimulatedClock, arm: StandinGen3) -> None:
    robot = make(clock, arm, close_step_timeout_s=0.05)
    robot.open()
    release = arm.block("tcp.disconnect")
    try:
        started_s = time.monotonic()
        robot.close()
        assert time.monotonic() - started_s < 1.0
    finally:
        release.set()


def test_a_stop_drops_the_pending_command(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    clock.advance(1.0)
    t0 = clock.now()
    robot.send_joint_velocities(command_for(1), t0)
    robot.send_joint_velocities(command_for(2), t0 + 0.01)  # pending
    robot.stop()
    robot.read_feedback(t0 + 0.05)
    assert [index_of(s) for s in arm.sent_speeds()[-2:]] == [1, 0]  # 2 never went out
    robot.send_joint_velocities(command_for(3), t0 + 0.06)  # after a stop, commands flow again
    assert index_of(arm.sent_speeds()[-1]) == 3


def test_a_command_overtaken_by_a_watchdog_stop_is_dropped(clock: SimulatedClock, arm: StandinGen3) -> None:
    """The loop thread is stuck in a call; a watchdog thread stops the arm meanwhile. The command the
    loop was about to send when it got stuck must not restart the arm afterwards."""
    robot = make(clock, arm, rpc_timeout_ms=50)
    robot.open()
    clock.advance(1.0)
    release = arm.block("RefreshFeedback")
    reader = threading.Thread(target=robot.read_feedback, args=(clock.now(),))
    sender = threading.Thread(target=robot.send_joint_velocities, args=(SPEEDS_RAD_S, clock.now()))
    try:
        reader.start()
        wait_until(lambda: bool(arm.named("RefreshFeedback")), "the loop in RefreshFeedback", poll_s=0.001)
        sender.start()
        wait_until(lambda: robot._throttle._last_send_s == clock.now(), "the slot taken", poll_s=0.001)
        robot.stop()  # does not wait for the stuck call beyond 2 x rpc_timeout
    finally:
        release.set()
        reader.join(timeout=2.0)
        sender.join(timeout=2.0)
    assert arm.sent_speeds()[-1] == [(i, 0.0) for i in range(7)]
    assert arm.speeds_deg_s == [0.0] * 7


# -- faults and bad values -----------------------------------------------------------------------


def test_robot_faults_are_reported(robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock) -> None:
    robot.open()
    assert robot.read_feedback(clock.now()).fault is None
    arm.inject_fault()
    fault = robot.read_feedback(clock.now()).fault
    assert fault is not None and f"IN_FAULT ({ARMSTATE_IN_FAULT})" in fault and "base fault banks" in fault
    clock.advance(1.0)
    with pytest.raises(AdapterOperationError, match="SendJointSpeedsCommand"):
        robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
    arm.clear_fault()
    arm.inject_fault(actuator=3)
    assert "actuator 3 fault banks" in str(robot.read_feedback(clock.now()).fault)
    arm.clear_fault()
    assert robot.read_feedback(clock.now()).fault is None


SIGNALLING_NAN = struct.unpack("<d", struct.pack("<Q", 0x7FF4000000000000))[0]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, SIGNALLING_NAN])
def test_a_non_finite_command_never_reaches_the_robot(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock, bad: float
) -> None:
    robot.open()
    clock.advance(1.0)
    robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
    robot.send_joint_velocities(SPEEDS_RAD_S * 0.5, clock.now() + 0.01)  # pending
    start = len(arm.calls)
    with pytest.raises(InvalidCommandError):
        robot.send_joint_velocities(np.array([0.1] * 6 + [bad]), clock.now() + 0.015)
    assert_stopped_after(arm, start)
    robot.read_feedback(clock.now() + 0.1)  # the pending command was dropped by the stop
    assert all(math.isfinite(v) for sent in arm.sent_speeds() for _, v in sent)
    assert arm.sent_speeds()[-1] == [(i, 0.0) for i in range(7)]
    fault = robot.read_feedback(clock.now() + 0.2).fault
    assert fault is not None and "invalid joint velocity command" in fault
    robot.acknowledge_fault()
    assert robot.read_feedback(clock.now() + 0.3).fault is None


def test_a_wrongly_sized_command_is_refused(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    start = len(arm.calls)
    with pytest.raises(InvalidCommandError):
        robot.send_joint_velocities(np.zeros(6), clock.now() + 1.0)
    assert_stopped_after(arm, start)


def test_a_failed_reading_keeps_the_previous_one(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    arm.fail("RefreshFeedback", times=1)
    with pytest.raises(AdapterOperationError, match="no feedback"):
        robot.read_feedback(clock.now())
    first = robot.read_feedback(clock.now())
    clock.advance(0.01)
    arm.fail("RefreshFeedback", times=1)
    again = robot.read_feedback(clock.now())
    assert again.receive_time_s == first.receive_time_s  # old stamp: the daemon sees it is stale
    assert robot.feedback_errors == 2
    clock.advance(0.01)
    assert robot.read_feedback(clock.now()).receive_time_s == clock.now()


def test_router_errors_are_latched_as_faults(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    robot.open()
    arm.router_error("connection lost")
    assert "router error" in str(robot.read_feedback(clock.now()).fault)
    assert "router error" in str(robot.read_feedback(clock.now()).fault)
    robot.acknowledge_fault()
    assert robot.read_feedback(clock.now()).fault is None


def test_standin_watchdog_stops_a_frozen_process(
    robot: KortexRobot, arm: StandinGen3, clock: SimulatedClock
) -> None:
    """Why the short connection_inactivity_timeout matters: one jump of the fake clock is a process
    frozen for 0.6 s (no thread ran, the keep-alive neither), and the arm stops its motion."""
    robot.open()
    clock.advance(1.0)
    robot.send_joint_velocities(SPEEDS_RAD_S, clock.now())
    clock.advance(0.6)
    assert np.all(robot.read_feedback(clock.now()).velocities_rad_s == 0.0)
    assert arm.watchdog_stops == 1


# -- config --------------------------------------------------------------------------------------


def test_config_defaults_and_bounds() -> None:
    config = KortexRobotConfig.model_validate({})
    assert (config.tcp_port, config.udp_port, config.joint_count) == (10000, 10001, 7)
    assert config.connection_inactivity_timeout_ms == 500 and config.command_rate_hz == 40.0
    assert "admin" not in repr(config.password)
    for bad in (
        {"command_rate_hz": 50.0},
        {"joint_count": 5},
        {"ip_address": "robot.local"},
        {"tcp_port": 10001},
        {"connection_inactivity_timeout_ms": 5000},
        {"connection_inactivity_timeout_ms": 100},  # under 2 x the keep-alive interval
        {"rpc_timeout_ms": 20},  # no round trip meets it
        {"ip_address": "fe80::1"},  # Kortex's transports are IPv4 only
        {"rate_hz": 40.0},
    ):
        with pytest.raises(ValidationError):
            KortexRobotConfig.model_validate(bad)
