"""The ``bodylink/state`` stream over real Zenoh obeys the paper's equations.

A daemon runs in this process on the simulated clock (the loopback backend: fake robot, simulated
operator) and publishes on a hermetic peer session listening on tcp/127.0.0.1:<free port>; a second
session connects to it and subscribes. What arrives must decode and must satisfy, message to
message, the control law of the mode (paper Eqs. 3-6):

- body: ``x* = R_W->H x_H->E* + x_W->H`` with the link constant;
- joystick: ``x*[k] - x*[k-1] = v_J[k] (t[k] - t[k-1])``;
- dual: ``x_H->E*[k] - x_H->E*[k-1] = R_W->H[k]^T v_J[k] (t[k] - t[k-1])``.

Publishing uses DROP congestion control, so only messages with consecutive ``seq`` are compared.
The equations hold while the daemon is ``armed``: it starts disarmed (the simulated participant arms
it after ``simulated_operator.arm_after_s``) and the run ends with a controlled stop (``run_ended``).
"""

from __future__ import annotations

import asyncio
import itertools
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from kit.realtime import wait_for_count, wait_until
from kit.zenoh_loopback import hermetic_config, loopback_endpoint

from adapters.loopback.fake_robot import FakeRobot
from daemon.clock import SimulatedClock
from daemon.config.loader import parse_config
from daemon.config.models import Config
from daemon.runtime import Daemon
from daemon.task.targets import trial_targets
from protocol.state import StateMessage, decode_state

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # Zenoh sessions

zenoh = pytest.importorskip("zenoh")

RUN_S = 3.0  # simulated time per run: armed at ~0.3 s, the operator reacts ~0.35 s later, then moves [s]
RATE_HZ = 200.0
TOLERANCE = 1e-9
MAX_IN_FLIGHT = 2  # published states a run lets be on their way before it waits for them
STOP_LIMIT_S = 0.3  # a controlled stop takes at most this long (cap speed to standstill) [s]


@dataclass
class StreamRun:
    """What a subscriber saw of one daemon run.

    Attributes:
        messages: the decoded messages, in arrival order.
        ticks: ticks the daemon ran.
        published: messages the daemon published.
        shown: every state the pipeline produced, in order, seen in process (none lost).
        arm_after_s: when the simulated participant asks to arm [s].
        stops_received: ``stop()`` calls the fake robot received (start, end of the stop, end of run).
        active_command_rad_s: the command the fake arm follows after the run [rad/s].
    """

    messages: list[StateMessage]
    ticks: int
    published: int
    shown: list[StateMessage]
    arm_after_s: float
    stops_received: int
    active_command_rad_s: tuple[float, ...]

    def consecutive_pairs(self) -> list[tuple[StateMessage, StateMessage]]:
        return [(a, b) for a, b in itertools.pairwise(self.messages) if b.seq == a.seq + 1]


def stream_run(
    mode: str,
    state_rate_hz: float | None = None,
    duration_s: float = RUN_S,
    display_rate_hz: float | None = None,
) -> StreamRun:
    """Run a daemon for ``duration_s`` of simulated time and collect its state stream (with a
    ``display_rate_hz``: the viewers' copy, ``<prefix>/state/display``, instead)."""
    endpoint = loopback_endpoint()
    zenoh_section = {"listen": [endpoint], "state_rate_hz": state_rate_hz, "display_rate_hz": display_rate_hz}
    config = parse_config(
        {"loop": {"rate_hz": RATE_HZ}, "control": {"mode": mode}, "zenoh": zenoh_section},
        f"<{mode} test config>",
    )
    payloads: list[bytes] = []
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:  # runs on a Zenoh thread
        with lock:
            payloads.append(sample.payload.to_bytes())

    def received() -> int:
        with lock:
            return len(payloads)

    def newest_seq() -> int:
        with lock:
            return decode_state(payloads[-1]).seq if payloads else -1

    shown: list[StateMessage] = []
    with Daemon(config, SimulatedClock()) as daemon:
        daemon.pipeline.displays.append(shown.append)
        publisher = daemon.publisher if display_rate_hz is None else daemon.display_publisher
        assert publisher is not None
        key = daemon.keys.state if display_rate_hz is None else daemon.keys.state_display

        published_seqs: list[int] = []

        def note_published(state: StateMessage) -> None:  # runs after the publisher's show()
            if publisher.published > len(published_seqs):
                published_seqs.append(state.seq)

        daemon.pipeline.displays.append(note_published)

        def keep_up(now_s: float) -> None:
            # The simulated clock publishes as fast as the CPU allows, while Zenoh's real-time queue
            # holds only a message or two: on a loaded machine an unpaced run drops bursts. Pace it
            # like a real-time run, where the subscriber keeps up: wait (bounded: a lost message must
            # not stall the run) until all but the newest MAX_IN_FLIGHT published states arrived.
            if len(published_seqs) > MAX_IN_FLIGHT:
                wanted_seq = published_seqs[-1 - MAX_IN_FLIGHT]
                deadline_s = time.monotonic() + 0.2
                while newest_seq() < wanted_seq and time.monotonic() < deadline_s:
                    time.sleep(0.0002)

        session = zenoh.open(hermetic_config(connect=[endpoint]))
        try:
            subscriber = session.declare_subscriber(key, on_sample)
            # The run takes well under a second of wall time: start it only once the daemon's
            # publisher knows about the subscriber, or the whole stream could go to nobody.
            wait_until(lambda: bool(publisher._publisher.matching_status.matching), "a matching subscriber")
            asyncio.run(daemon.run(duration_s, on_tick=keep_up))
            # DROP congestion control may lose a few: wait for all, or until nothing more arrives.
            wait_for_count(received, publisher.published)
            subscriber.undeclare()
        finally:
            session.close()
        ticks, published = daemon.stats.ticks, publisher.published
        robot = daemon.robot
        assert isinstance(robot, FakeRobot)
        stops, active = robot.stops_received, tuple(robot.active_command_rad_s.tolist())
    with lock:
        messages = [decode_state(payload) for payload in payloads]
    arm_after_s = config.simulated_operator.arm_after_s
    assert arm_after_s is not None
    return StreamRun(messages, ticks, published, shown, arm_after_s, stops, active)


@pytest.fixture(scope="module")
def body_run() -> StreamRun:
    return stream_run("body")


@pytest.fixture(scope="module")
def joystick_run() -> StreamRun:
    return stream_run("joystick")


@pytest.fixture(scope="module")
def dual_run() -> StreamRun:
    return stream_run("dual")


@pytest.fixture(scope="module")
def all_runs(body_run: StreamRun, joystick_run: StreamRun, dual_run: StreamRun) -> tuple[StreamRun, ...]:
    return (body_run, joystick_run, dual_run)


def rotation_of(quat_xyzw: tuple[float, float, float, float]) -> np.ndarray:
    """R_W->H of a quaternion (x, y, z, w), built column by column as the rotated basis vectors.

    Written independently of ``common.rotations`` so the test does not share its code under test:
    ``q v q*`` as ``v + 2w (u x v) + 2 u x (u x v)``.
    """
    q = np.array(quat_xyzw) / np.linalg.norm(quat_xyzw)
    u, w = q[:3], q[3]
    columns = [e + 2.0 * w * np.cross(u, e) + 2.0 * np.cross(u, np.cross(u, e)) for e in np.eye(3)]
    return np.column_stack(columns)


def angle_between(a_xyzw: tuple[float, ...], b_xyzw: tuple[float, ...]) -> float:
    """Rotation angle between two unit quaternions [rad]."""
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(a_xyzw, b_xyzw)))))


def tracking(message: StateMessage) -> bool:
    """Armed with a body pose: the body and dual equations apply."""
    return message.status == "armed" and message.body_pose_in_world is not None


def body_tip(message: StateMessage) -> np.ndarray:
    """Eqs. 4-5 applied to the message's own body pose and link [m]."""
    assert message.body_pose_in_world is not None
    pose = message.body_pose_in_world
    tip = rotation_of(pose.quat_xyzw) @ np.array(message.link_in_body) + np.array(pose.position)
    return np.asarray(tip, dtype=np.float64)


# --- the stream itself ----------------------------------------------------------------------------


def test_stream_arrives_decoded_and_in_order(all_runs: tuple[StreamRun, ...]) -> None:
    for run in all_runs:
        # The run's time, then the ticks of the controlled stop that ends it.
        assert RUN_S * RATE_HZ - 1 <= run.ticks <= (RUN_S + STOP_LIMIT_S) * RATE_HZ + 1
        assert run.published == run.ticks, "state_rate_hz null publishes every tick"
        # Loopback TCP with one subscriber: nearly all arrive (DROP may lose a few).
        assert len(run.messages) >= 0.9 * run.published
        seqs = [m.seq for m in run.messages]
        assert all(b > a for a, b in itertools.pairwise(seqs)), "seq increases"
        times = [m.t for m in run.messages]
        assert all(b > a for a, b in itertools.pairwise(times))
        assert len(run.consecutive_pairs()) >= 0.8 * run.published
        # The seq is the tick counter on the simulated clock's grid (t0 = 0).
        for message in run.messages:
            assert message.t == pytest.approx(message.seq / RATE_HZ, abs=TOLERANCE)


def test_what_arrives_is_what_the_pipeline_produced(all_runs: tuple[StreamRun, ...]) -> None:
    for run in all_runs:
        assert len(run.shown) == run.ticks and [m.seq for m in run.shown] == list(range(run.ticks))
        for message in run.messages:
            assert message == run.shown[message.seq]


def test_the_daemon_starts_disarmed_and_still_and_the_participant_arms_it(
    all_runs: tuple[StreamRun, ...],
) -> None:
    for run in all_runs:
        first_armed = next(m for m in run.shown if m.status == "armed")
        assert run.arm_after_s <= first_armed.t <= run.arm_after_s + 2.0 / RATE_HZ + TOLERANCE
        before = run.shown[: first_armed.seq]
        for message in before:
            assert message.status == "disarmed" and message.stop_reason is None
            assert not any(message.joint_velocity_command), "no motion before the first arm"
            assert message.target is None, "the trial is built at the first arm"
            np.testing.assert_allclose(
                message.effector_position_in_world, before[0].effector_position_in_world, atol=0.0
            )
        # The trial is built around the effector at the first arm.
        task = Config().task
        targets = trial_targets(
            np.array(first_armed.effector_position_in_world), task.sphere_radius_m, task.sphere_targets
        )
        assert first_armed.target is not None and first_armed.target.index == 0
        np.testing.assert_allclose(first_armed.target.position_in_world, targets[0], atol=TOLERANCE)


def test_every_run_ends_with_a_controlled_stop(all_runs: tuple[StreamRun, ...]) -> None:
    for run in all_runs:
        statuses = [m.status for m in run.shown]
        # disarmed, then armed, then stopping, then disarmed: each once, in that order.
        order = [status for i, status in enumerate(statuses) if i == 0 or status != statuses[i - 1]]
        assert order == ["disarmed", "armed", "stopping", "disarmed"], order
        stopping = [m for m in run.shown if m.status == "stopping"]
        assert all(m.stop_reason == "run_ended" and "stop_ramp" in m.reasons for m in stopping)
        assert stopping[0].t >= RUN_S - 1.0 / RATE_HZ - TOLERANCE
        # The last tick: disarmed, latched for run_ended, exactly zero; the fake arm was told to stop
        # (at start, at the end of the stop, and when the run returned) and follows no command.
        final = run.shown[-1]
        assert final.status == "disarmed" and final.stop_reason == "run_ended"
        assert "latched:run_ended" in final.reasons
        assert not any(final.joint_velocity_command)
        assert final.t - stopping[0].t <= STOP_LIMIT_S
        assert run.stops_received >= 3
        assert not any(run.active_command_rad_s)


# --- the paper's equations, message to message ----------------------------------------------------


def test_body_mode_tip_is_the_body_pose_applied_to_a_constant_link(body_run: StreamRun) -> None:
    messages = [m for m in body_run.messages if tracking(m)]
    assert all(tracking(m) for m in body_run.shown if m.status == "armed"), "armed: a body pose"
    armed_ticks = sum(m.status == "armed" for m in body_run.shown)
    assert armed_ticks >= (RUN_S - body_run.arm_after_s) * RATE_HZ - 2
    # Of what arrived, the armed share (~89 %: the first 0.3 s are disarmed, the end is a stop).
    assert len(messages) >= 0.8 * len(body_run.messages)
    link = np.array(messages[0].link_in_body)
    for message in messages:
        np.testing.assert_allclose(message.link_in_body, link, rtol=0.0, atol=TOLERANCE)
        np.testing.assert_allclose(message.desired_position_in_world, body_tip(message), atol=TOLERANCE)
        assert message.joystick_velocity_in_world == (0.0, 0.0, 0.0)
    # Not vacuous: the body turned and the tip went somewhere.
    assert np.ptp([m.desired_position_in_world for m in messages], axis=0).max() > 0.02
    first = messages[0].body_pose_in_world
    assert first is not None
    angles = [angle_between(m.body_pose_in_world.quat_xyzw, first.quat_xyzw) for m in messages]  # type: ignore[union-attr]
    assert max(angles) > math.radians(2.0)


def test_joystick_mode_integrates_the_joystick_velocity(joystick_run: StreamRun) -> None:
    pairs = joystick_run.consecutive_pairs()
    moving = 0
    for previous, current in pairs:
        dt_s = current.t - previous.t
        assert dt_s == pytest.approx(1.0 / RATE_HZ, abs=TOLERANCE)
        if current.status == "disarmed" and previous.status != "disarmed":
            # Stopped: the display moves the desired point to the effector, where the next arm
            # anchors the link (no jump then); not an integration step.
            assert current.desired_position_in_world == current.effector_position_in_world
            continue
        velocity = np.array(current.joystick_velocity_in_world)
        step = np.subtract(current.desired_position_in_world, previous.desired_position_in_world)
        np.testing.assert_allclose(step, velocity * dt_s, rtol=0.0, atol=TOLERANCE)
        moving += bool(np.any(velocity))
    assert moving >= 50, "the simulated operator pushed the joystick for a while"


def test_dual_mode_grows_the_link_by_the_joystick_velocity_in_the_body_frame(dual_run: StreamRun) -> None:
    pairs = [(a, b) for a, b in dual_run.consecutive_pairs() if tracking(a) and tracking(b)]
    assert all(tracking(m) for m in dual_run.shown if m.status == "armed")
    assert len(pairs) >= 0.7 * len(dual_run.messages)  # ~89 % of the run is armed
    moving = 0
    for previous, current in pairs:
        assert current.body_pose_in_world is not None
        dt_s = current.t - previous.t
        velocity = np.array(current.joystick_velocity_in_world)
        rotation = rotation_of(current.body_pose_in_world.quat_xyzw)
        growth = np.subtract(current.link_in_body, previous.link_in_body)
        np.testing.assert_allclose(growth, rotation.T @ velocity * dt_s, rtol=0.0, atol=TOLERANCE)
        np.testing.assert_allclose(current.desired_position_in_world, body_tip(current), atol=TOLERANCE)
        moving += bool(np.any(velocity))
    assert moving >= 20, "the simulated operator used the joystick in dual mode"
    links = np.array([current.link_in_body for _, current in pairs])
    assert np.ptp(links, axis=0).max() > 0.001, "the link changed length or direction"


# --- decimation -----------------------------------------------------------------------------------


def test_the_viewers_copy_comes_at_the_display_rate() -> None:
    """``<prefix>/state/display`` at ``display_rate_hz`` (50 Hz on a 200 Hz loop: every fourth tick),
    the very messages of the state on those ticks."""
    run = stream_run("dual", duration_s=2.0, display_rate_hz=50.0)
    assert run.published == math.ceil(run.ticks / 4)
    assert len(run.messages) >= 0.9 * run.published
    assert all(m.seq % 4 == 0 for m in run.messages)
    by_seq = {state.seq: state for state in run.shown}
    assert all(message == by_seq[message.seq] for message in run.messages)


def test_state_rate_decimates_to_every_fourth_tick() -> None:
    run = stream_run("dual", state_rate_hz=50.0, duration_s=2.0)
    assert 400 <= run.ticks <= (2.0 + STOP_LIMIT_S) * RATE_HZ + 1  # 2 s, then the controlled stop
    assert run.published == math.ceil(run.ticks / 4)
    assert len(run.messages) >= 0.9 * run.published
    assert all(m.seq % 4 == 0 for m in run.messages)
    pairs = [(a, b) for a, b in itertools.pairwise(run.messages) if b.seq == a.seq + 4]
    assert len(pairs) >= 80
    for previous, current in pairs:
        assert current.t - previous.t == pytest.approx(0.02, abs=TOLERANCE)
