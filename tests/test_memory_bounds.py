"""The daemon's memory budget (issue 10): every structure that grows with the tick count is bounded.

A long run must not grow its resident memory: whatever is kept per tick (a lateness window, the
operator's view of the state stream, the arm's queue of delayed commands, the status history, the
reports and commands queued for the next tick) has a bound that does not depend on how long the
daemon has run. Checked by counting, on the simulated clock: no timing, no RSS.
``scripts/bench_memory.py`` measures the resident memory of a real-clock run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from adapters.base import RobotDescription
from adapters.loopback.config import FakeRobotConfig
from adapters.loopback.fake_robot import FakeRobot
from daemon.clock import SimulatedClock
from daemon.commands.queue import MAX_PENDING, CommandQueue
from daemon.config.models import Config
from daemon.decide.supervisor import SafetySupervisor
from daemon.loop import LATENESS_WINDOW, LoopStats
from daemon.runtime import Daemon

pytestmark = pytest.mark.slow  # a long loopback run

RATE_HZ = 200.0
PERIOD_S = 1.0 / RATE_HZ


def test_the_lateness_window_keeps_at_most_its_size_however_many_ticks() -> None:
    stats = LoopStats()
    window_bytes = stats._lateness_s.nbytes
    for tick in range(LATENESS_WINDOW + 1000):
        stats.record_lateness(1e-6 * (tick % 7))
        stats.ticks += 1
    assert stats.lateness_s.size == LATENESS_WINDOW
    assert stats._lateness_s.nbytes == window_bytes  # a ring buffer, never reallocated larger
    # The newest samples overwrote the oldest: the last tick's value is at its slot.
    last = LATENESS_WINDOW + 999
    assert stats.lateness_s[last % LATENESS_WINDOW] == 1e-6 * (last % 7)


def test_the_status_history_keeps_the_last_hundred_transitions_and_counts_them_all() -> None:
    supervisor = SafetySupervisor()
    cycles = 400
    for cycle in range(cycles):
        t_s = float(cycle)
        assert supervisor.arm([], t_s) is None
        supervisor.stop("test", t_s + 0.1)
        supervisor.stop_complete(t_s + 0.2)
    assert supervisor.transition_count == 3 * cycles
    assert len(supervisor.transitions) == 100
    assert supervisor.transitions[-1].after == "disarmed"


def test_the_fake_arm_keeps_only_the_commands_still_in_flight() -> None:
    description = RobotDescription(
        "test",
        lower_limits_rad=np.full(3, -np.inf),
        upper_limits_rad=np.full(3, np.inf),
        velocity_limits_rad_s=np.ones(3),
        start_joint_positions_rad=np.zeros(3),
    )
    latency_s = 0.01
    robot = FakeRobot(description, lag_s=0.03, latency_s=latency_s)
    in_flight = math.ceil(latency_s / PERIOD_S) + 1
    for tick in range(20_000):
        now_s = tick * PERIOD_S
        robot.read_feedback(now_s)
        robot.send_joint_velocities(np.full(3, 0.01), now_s)
        assert len(robot._pending) <= in_flight
    assert robot.commands_received == 20_000


def test_the_command_queue_refuses_beyond_its_bound_when_nobody_drains_it() -> None:
    queue = CommandQueue()
    requests = [queue.submit("stop", origin="test") for _ in range(10 * MAX_PENDING)]
    assert queue.refused == 9 * MAX_PENDING
    assert all(r.reply is not None and r.reply.reason == "command_queue_full" for r in requests[MAX_PENDING:])
    assert len(queue.drain()) == MAX_PENDING
    assert queue.drain() == []


def test_a_long_loopback_run_keeps_every_per_tick_structure_bounded() -> None:
    config = Config.model_validate({"zenoh": {"enabled": False}, "loop": {"rate_hz": RATE_HZ}})
    clock = SimulatedClock()
    ticks = 1200  # 6 s: past the arm request, moving toward the first target
    with Daemon(config, clock) as daemon:
        operator = daemon.adapter_context.find_shared("simulated_operator")
        assert operator is not None
        robot = daemon.robot
        assert isinstance(robot, FakeRobot)
        seen_bound = math.ceil(config.simulated_operator.visual_delay_s * RATE_HZ) + 2
        assert isinstance(config.robot.adapter, FakeRobotConfig)
        pending_bound = math.ceil(config.robot.adapter.latency_s * RATE_HZ) + 1
        longest_seen = longest_pending = 0
        for _ in range(ticks):
            clock.advance(PERIOD_S)
            daemon.tick(clock.now())
            longest_seen = max(longest_seen, len(operator._seen))
            longest_pending = max(longest_pending, len(robot._pending))
            assert len(daemon.pipeline.inbox) == 0  # drained by every tick
        assert daemon.pipeline.status == "armed"  # the run did move the arm
        assert daemon.pipeline.tick == ticks
    # What the participant has seen is kept for the visual delay only, not for the whole run.
    assert longest_seen <= seen_bound
    assert longest_pending <= pending_bound
    assert len(daemon.pipeline.supervisor.transitions) <= 100
