"""adapters.loopback.fake_robot: the loopback arm integrates commanded joint velocities like a real one.

Checked against independent integrations: the exact sum with no lag and no latency, a fine explicit
Euler integration of ``dv/dt = (v_cmd - v) / lag`` with lag; and against itself polled at different
rates (the arm integrates in closed form up to each time it is asked, so polling must not matter).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose

from adapters.base import AdapterInitError, AdapterOperationError, RobotAdapter, RobotDescription
from adapters.loopback.config import FakeRobotConfig
from adapters.loopback.fake_robot import FakeRobot, create
from adapters.registry import AdapterContext
from daemon.clock import SimulatedClock

INF = np.inf
# Two continuous joints around one limited joint; the limits are far from where commands take it,
# except in the tests about limits.
WIDE = RobotDescription(
    "test",
    lower_limits_rad=np.array([-INF, -50.0, -INF]),
    upper_limits_rad=np.array([INF, 50.0, INF]),
    velocity_limits_rad_s=np.ones(3),
    start_joint_positions_rad=np.array([0.1, -0.2, 0.3]),
)
TIGHT = RobotDescription(
    "test",
    lower_limits_rad=np.array([-INF, -0.5, -1.0]),
    upper_limits_rad=np.array([INF, 0.4, 1.0]),
    velocity_limits_rad_s=np.ones(3),
    start_joint_positions_rad=np.zeros(3),
)

commands = arrays(np.float64, (3,), elements=st.floats(-1.0, 1.0))


@st.composite
def schedules(draw: st.DrawFn, max_commands: int = 8) -> list[tuple[float, np.ndarray]]:
    """Commands with their send times, in order, from t = 0."""
    gaps = draw(st.lists(st.floats(0.0, 0.2), min_size=1, max_size=max_commands))
    times = np.cumsum([0.0, *gaps[1:]])
    return [(float(t), draw(commands)) for t in times]


def _play(
    robot: FakeRobot, schedule: list[tuple[float, np.ndarray]], end_s: float, poll_s: float | None
) -> None:
    """Send the schedule; between sends, poll the feedback every ``poll_s`` (None: never)."""
    events = [*schedule, (end_s, None)]
    for (t_s, command), (next_s, _) in itertools.pairwise(events):
        assert command is not None
        robot.send_joint_velocities(command, t_s)
        if poll_s is not None:
            for poll in np.arange(t_s, next_s, poll_s)[1:]:
                robot.read_feedback(float(poll))


def test_fake_robot_is_a_robot_adapter() -> None:
    assert isinstance(FakeRobot(WIDE, 0.0, 0.0), RobotAdapter)


def test_starts_at_rest_at_the_start_pose() -> None:
    robot = FakeRobot(WIDE, lag_s=0.03, latency_s=0.01)
    feedback = robot.read_feedback(5.0)
    assert_allclose(feedback.positions_rad, WIDE.start_joint_positions_rad)
    assert_allclose(feedback.velocities_rad_s, 0.0)
    assert feedback.receive_time_s == 5.0 and feedback.fault is None


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(schedules(), st.floats(0.001, 0.5))
def test_no_lag_no_latency_integrates_exactly(
    schedule: list[tuple[float, np.ndarray]], tail_s: float
) -> None:
    robot = FakeRobot(WIDE, lag_s=0.0, latency_s=0.0)
    end_s = schedule[-1][0] + tail_s
    _play(robot, schedule, end_s, poll_s=None)
    expected = WIDE.start_joint_positions_rad.copy()
    for (t_s, command), next_s in zip(schedule, [*(t for t, _ in schedule[1:]), end_s], strict=True):
        expected = expected + command * (next_s - t_s)
    feedback = robot.read_feedback(end_s)
    assert_allclose(feedback.positions_rad, expected, atol=1e-12)
    assert_allclose(feedback.velocities_rad_s, schedule[-1][1])


def _euler(
    description: RobotDescription,
    schedule: list[tuple[float, np.ndarray]],
    lag_s: float,
    latency_s: float,
    end_s: float,
    step_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The reference: explicit Euler of the first-order velocity loop, command effective after latency."""
    positions = description.start_joint_positions_rad.copy()
    velocities = np.zeros(3)
    effective = [(t + latency_s, c) for t, c in schedule]
    command = np.zeros(3)
    for k in range(round(end_s / step_s)):
        t_s = k * step_s
        while effective and effective[0][0] <= t_s + 1e-12:
            command = effective.pop(0)[1]
        velocities = velocities + (command - velocities) * step_s / lag_s
        positions = positions + velocities * step_s
    return positions, velocities


@pytest.mark.slow
def test_first_order_lag_matches_a_fine_euler_integration() -> None:
    schedule = [(0.0, np.array([0.5, -0.3, 0.2])), (0.07, np.array([-0.4, 0.6, 0.0])), (0.19, np.zeros(3))]
    for lag_s, latency_s in ((0.03, 0.0), (0.05, 0.012)):
        robot = FakeRobot(WIDE, lag_s=lag_s, latency_s=latency_s)
        _play(robot, schedule, end_s=0.3, poll_s=None)
        feedback = robot.read_feedback(0.3)
        positions, velocities = _euler(WIDE, schedule, lag_s, latency_s, 0.3, step_s=1e-5)
        assert_allclose(feedback.positions_rad, positions, atol=2e-5)
        assert_allclose(feedback.velocities_rad_s, velocities, atol=2e-4)


def test_step_response_is_first_order() -> None:
    lag_s, command = 0.04, np.array([0.3, 0.0, -0.2])
    robot = FakeRobot(WIDE, lag_s=lag_s, latency_s=0.0)
    robot.send_joint_velocities(command, 0.0)
    feedback = robot.read_feedback(lag_s)
    assert_allclose(feedback.velocities_rad_s, command * (1.0 - math.exp(-1.0)), atol=1e-12)
    travel = command * (lag_s - lag_s * (1.0 - math.exp(-1.0)))
    assert_allclose(feedback.positions_rad - WIDE.start_joint_positions_rad, travel, atol=1e-12)


def test_latency_delays_the_effect() -> None:
    robot = FakeRobot(WIDE, lag_s=0.0, latency_s=0.05)
    command = np.array([1.0, 0.0, -1.0])
    robot.send_joint_velocities(command, 0.1)
    assert_allclose(robot.active_command_rad_s, 0.0)
    before = robot.read_feedback(0.149)
    assert_allclose(before.positions_rad, WIDE.start_joint_positions_rad)
    assert_allclose(before.velocities_rad_s, 0.0)
    after = robot.read_feedback(0.2)
    assert_allclose(after.positions_rad, WIDE.start_joint_positions_rad + command * 0.05, atol=1e-12)
    assert_allclose(robot.active_command_rad_s, command)


def test_delayed_commands_take_effect_in_order() -> None:
    robot = FakeRobot(WIDE, lag_s=0.0, latency_s=0.05)
    first, second = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    robot.send_joint_velocities(first, 0.0)
    robot.send_joint_velocities(second, 0.02)
    feedback = robot.read_feedback(0.1)
    # first from 0.05 to 0.07, second from 0.07 to 0.1
    expected = WIDE.start_joint_positions_rad + first * 0.02 + second * 0.03
    assert_allclose(feedback.positions_rad, expected, atol=1e-12)
    assert robot.commands_received == 2


@pytest.mark.parametrize("lag_s", [0.0, 0.03])
def test_last_command_stays_in_force(lag_s: float) -> None:
    """Like a Gen3: a joint speed command runs until replaced or stopped, however long nothing is sent."""
    robot = FakeRobot(WIDE, lag_s=lag_s, latency_s=0.0)
    command = np.array([0.2, -0.1, 0.05])
    robot.send_joint_velocities(command, 0.0)
    feedback = robot.read_feedback(10.0)
    travel = command * 10.0 - command * lag_s * (1.0 - math.exp(-10.0 / lag_s)) if lag_s else command * 10.0
    assert_allclose(feedback.positions_rad, WIDE.start_joint_positions_rad + travel, atol=1e-9)
    assert_allclose(feedback.velocities_rad_s, command, atol=1e-12)


def test_stop_zeros_at_once_and_drops_pending_commands() -> None:
    robot = FakeRobot(WIDE, lag_s=0.0, latency_s=0.05)
    robot.send_joint_velocities(np.array([1.0, 1.0, 1.0]), 0.0)
    moving = robot.read_feedback(0.1)
    robot.send_joint_velocities(np.array([-1.0, -1.0, -1.0]), 0.1)  # would act at 0.15: must be dropped
    robot.stop()
    assert_allclose(robot.active_command_rad_s, 0.0)
    later = robot.read_feedback(1.0)
    assert_allclose(later.positions_rad, moving.positions_rad, atol=1e-12)
    assert_allclose(later.velocities_rad_s, 0.0)
    robot.stop()  # more than once is fine
    assert robot.stops_received == 2


def test_stop_with_lag_decays_to_rest() -> None:
    robot = FakeRobot(WIDE, lag_s=0.03, latency_s=0.0)
    robot.send_joint_velocities(np.array([0.5, 0.5, 0.5]), 0.0)
    robot.read_feedback(0.5)
    robot.stop()
    stopped = robot.read_feedback(1.0)
    assert np.all(np.abs(stopped.velocities_rad_s) < 1e-6)
    assert_allclose(robot.read_feedback(2.0).positions_rad, stopped.positions_rad, atol=1e-6)


def test_stop_takes_effect_when_it_is_called() -> None:
    """A stop at t = 1 s after a command at t = 0 leaves the arm where the command had taken it by then,
    whether or not the feedback was read in between (as on a real arm)."""
    clock = SimulatedClock()
    robot = create(FakeRobotConfig(lag_s=0.0, latency_s=0.0), AdapterContext(now_s=clock.now, robot=WIDE))
    command = np.array([0.1, 0.0, 0.0])
    robot.send_joint_velocities(command, clock.now())
    clock.advance(1.0)
    robot.stop()
    clock.advance(1.0)
    feedback = robot.read_feedback(clock.now())
    assert_allclose(feedback.positions_rad, WIDE.start_joint_positions_rad + command * 1.0, atol=1e-12)


def test_close_stops() -> None:
    robot = FakeRobot(WIDE, lag_s=0.0, latency_s=0.0)
    robot.open()
    robot.send_joint_velocities(np.ones(3), 0.0)
    robot.read_feedback(0.1)
    robot.close()
    assert robot.stops_received == 1
    assert_allclose(robot.active_command_rad_s, 0.0)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(schedules(), st.floats(0.0, 0.03), st.floats(0.0, 0.05))
def test_joint_limits_hold(schedule: list[tuple[float, np.ndarray]], lag_s: float, latency_s: float) -> None:
    robot = FakeRobot(TIGHT, lag_s=lag_s, latency_s=latency_s)
    sends = {round(t / 0.005): 20.0 * c for t, c in schedule}  # fast enough to reach the limits
    for tick in range(max(sends) + 60):
        now_s = tick * 0.005
        positions = robot.read_feedback(now_s).positions_rad
        assert np.all(positions >= TIGHT.lower_limits_rad) and np.all(positions <= TIGHT.upper_limits_rad)
        if tick in sends:
            robot.send_joint_velocities(sends[tick], now_s)


def test_limited_joint_stops_at_its_limit_continuous_joint_does_not() -> None:
    robot = FakeRobot(TIGHT, lag_s=0.0, latency_s=0.0)
    robot.send_joint_velocities(np.array([1.0, 1.0, -1.0]), 0.0)
    feedback = robot.read_feedback(10.0)
    assert_allclose(feedback.positions_rad, [10.0, 0.4, -1.0])
    assert_allclose(feedback.velocities_rad_s, [1.0, 0.0, 0.0])
    # Away from the limit is allowed at once.
    robot.send_joint_velocities(np.array([0.0, -0.1, 0.1]), 10.0)
    assert_allclose(robot.read_feedback(11.0).positions_rad, [10.0, 0.3, -0.9], atol=1e-12)


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(schedules(), st.floats(0.0, 0.05), st.floats(0.0, 0.05), st.sampled_from([0.001, 0.005, 0.013, 0.05]))
def test_results_do_not_depend_on_polling(
    schedule: list[tuple[float, np.ndarray]], lag_s: float, latency_s: float, poll_s: float
) -> None:
    end_s = schedule[-1][0] + 0.2
    rarely, often = FakeRobot(WIDE, lag_s, latency_s), FakeRobot(WIDE, lag_s, latency_s)
    _play(rarely, schedule, end_s, poll_s=None)
    _play(often, schedule, end_s, poll_s=poll_s)
    a, b = rarely.read_feedback(end_s), often.read_feedback(end_s)
    assert_allclose(a.positions_rad, b.positions_rad, atol=1e-9)
    assert_allclose(a.velocities_rad_s, b.velocities_rad_s, atol=1e-9)


def test_polling_does_not_matter_at_a_joint_limit_with_lag() -> None:
    """Joint 2 runs toward its upper limit; the command reverses just before it: the lagged velocity
    carries it to the limit, where it must stop (velocity zero) before coming back."""
    description = RobotDescription("test", np.array([-1.0]), np.array([0.03]), np.ones(1), np.zeros(1))

    def run(poll: bool) -> np.ndarray:
        robot = FakeRobot(description, lag_s=0.03, latency_s=0.0)
        robot.send_joint_velocities(np.array([1.0]), 0.0)
        robot.send_joint_velocities(np.array([-1.0]), 0.05)
        if poll:
            for t_s in np.arange(0.051, 0.2, 0.001):
                robot.read_feedback(float(t_s))
        return robot.read_feedback(0.2).positions_rad

    assert_allclose(run(poll=False), run(poll=True), atol=1e-6)


def test_command_shape_is_checked() -> None:
    robot = FakeRobot(WIDE, 0.0, 0.0)
    with pytest.raises(AdapterOperationError, match="expected 3 joint velocities"):
        robot.send_joint_velocities(np.zeros(2), 0.0)
    assert robot.commands_received == 0


def test_a_non_finite_command_is_refused_and_the_arm_stopped_as_kortex_does() -> None:
    robot = FakeRobot(WIDE, 0.0, 0.0)
    robot.send_joint_velocities(np.array([0.1, 0.0, 0.0]), 0.0)
    moving = robot.read_feedback(0.1)
    with pytest.raises(AdapterOperationError, match="non-finite"):
        robot.send_joint_velocities(np.array([np.nan, 0.0, 0.0]), 0.1)
    assert not robot.active_command_rad_s.any()
    still = robot.read_feedback(0.3)
    assert np.isfinite(still.positions_rad).all()
    assert_allclose(still.positions_rad, moving.positions_rad, atol=1e-12)


def test_factory_starts_at_the_daemon_clock_and_needs_the_model() -> None:
    clock = SimulatedClock(start_s=7.0)
    robot = create(FakeRobotConfig(lag_s=0.0, latency_s=0.0), AdapterContext(now_s=clock.now, robot=WIDE))
    robot.send_joint_velocities(np.array([1.0, 0.0, 0.0]), 7.0)
    assert_allclose(robot.read_feedback(7.5).positions_rad[0], 0.1 + 0.5)
    with pytest.raises(AdapterInitError):
        create(FakeRobotConfig(), AdapterContext(now_s=clock.now))


class _AlwaysExact(FakeRobot):
    """The loopback arm without its quick path: every interval through the exact limit search."""

    def _integrate_clear_of_limits(self, duration_s: float) -> bool:
        return False


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(schedules(), st.floats(0.0, 0.05), st.floats(0.0, 0.05))
def test_the_quick_path_is_the_exact_one_bit_for_bit(
    schedule: list[tuple[float, np.ndarray]], lag_s: float, latency_s: float
) -> None:
    """Away from the limits the arm takes a shortcut; it must change nothing, down to the last bit
    (the reference recordings replay with this arm bit for bit), near the limits (TIGHT) too."""
    for description, scale in ((WIDE, 1.0), (TIGHT, 20.0)):
        quick, exact = FakeRobot(description, lag_s, latency_s), _AlwaysExact(description, lag_s, latency_s)
        scaled = [(t_s, scale * command) for t_s, command in schedule]
        _play(quick, scaled, scaled[-1][0] + 0.2, poll_s=0.005)
        _play(exact, scaled, scaled[-1][0] + 0.2, poll_s=0.005)
        a, b = quick.read_feedback(scaled[-1][0] + 0.3), exact.read_feedback(scaled[-1][0] + 0.3)
        np.testing.assert_array_equal(a.positions_rad, b.positions_rad)
        np.testing.assert_array_equal(a.velocities_rad_s, b.velocities_rad_s)


class _CountingSearches(FakeRobot):
    """The loopback arm counting its exact limit searches."""

    searches = 0

    def _leaves_limits_by(self, *args: object) -> bool:
        self.searches += 1
        return super()._leaves_limits_by(*args)  # type: ignore[arg-type]


def test_away_from_the_limits_no_limit_search() -> None:
    """The exact search costs a daemon tick more than the servo itself: at rest, with joints at rest
    among moving ones, and moving far from the limits, the arm does without it; at a limit it does."""
    robot = _CountingSearches(TIGHT, lag_s=0.03, latency_s=0.01)
    for tick in range(200):
        now_s = tick * 0.005
        robot.read_feedback(now_s)
        robot.send_joint_velocities(np.array([0.5, 0.0 if tick < 100 else 0.2, 0.0]), now_s)
    assert robot.searches == 0
    robot.send_joint_velocities(np.array([0.0, 5.0, 0.0]), 1.0)
    robot.read_feedback(1.5)
    assert robot.searches > 0
