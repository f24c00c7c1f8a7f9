"""What every backend of a seam must do, stated once per seam and run on each backend's fakes.

One contract class per seam of ``adapters.base`` (:class:`RobotContract`, :class:`BodySourceContract`,
:class:`JoystickSourceContract`); each ``Test*`` subclass names one backend (its rig in
``tests/kit/backends.py``). A backend the daemon can be configured with and that is missing here is
a backend nothing checks against the seam.

The daemon's clock is a :class:`~daemon.clock.SimulatedClock` far from every sender's clock, so a
stamp taken from the wrong clock fails; the senders are real loopback sockets and Zenoh sessions.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np
import pytest
from kit.backends import (
    MOVING_DEFLECTION,
    QUAT_IN_WORLD_XYZW,
    BridgeBodyRig,
    BridgeJoystickRig,
    FakeRobotRig,
    HoloLensRig,
    KortexRig,
    NatNetRig,
    RobotRig,
    SimulatedBodyRig,
    SimulatedJoystickRig,
    SourceRig,
    SpaceMouseRig,
)
from kit.realtime import wait_until

from adapters.base import (
    BodyPoseSource,
    JointFeedback,
    JoystickSample,
    JoystickSource,
    PoseSample,
    RobotAdapter,
)
from daemon.sense.input_frame import adapter_drop_reason, adapter_dropped

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # loopback UDP and Zenoh sessions

HEALTH_LIMIT = 64  # daemon.sense.input_frame keeps this much of a health report
DROP_REASON_LIMIT = 120
SHORT_WORD = re.compile(r"[a-z][a-z0-9_:.\-]*")
TICK_S = 0.005


def assert_short_word(value: object, limit: int) -> None:
    assert isinstance(value, str), f"{value!r} is not a str"
    assert 0 < len(value) <= limit and SHORT_WORD.fullmatch(value), f"{value!r} is not a short word"


def assert_health(source: Any, now_s: float) -> None:
    health = source.health(now_s)
    if health is not None:
        assert_short_word(health, HEALTH_LIMIT)


def threads_now() -> set[threading.Thread]:
    # Threads a foreign (Zenoh) thread registered by calling into Python never end: not ours.
    return {t for t in threading.enumerate() if not isinstance(t, threading._DummyThread)}


def satisfies(value: object, kind: type) -> bool:
    """``isinstance`` for a class attribute's type (which would narrow ``Any`` to ``object``)."""
    return isinstance(value, kind)


def assert_no_thread_left(before: set[threading.Thread]) -> None:
    wait_until(lambda: not (threads_now() - before), "the adapter's threads to end", 3.0)


# -- inputs --------------------------------------------------------------------------------------


class SourceContract:
    """What a body source and a joystick source share."""

    make_rig: ClassVar[type[SourceRig]]
    protocol: ClassVar[type]
    sample_type: ClassVar[type]

    @pytest.fixture
    def rig(self) -> Iterator[SourceRig]:
        rig = self.make_rig()
        yield rig
        rig.teardown()

    def assert_first_value(self, rig: SourceRig, sample: object) -> None:
        """Before any sample: None, or the backend's documented at-rest value stamped now."""
        if rig.rest_before_first_sample:
            assert isinstance(sample, JoystickSample)
            assert np.all(sample.deflection == 0.0) and sample.receive_time_s == rig.clock.now()
        else:
            assert sample is None

    def test_open_then_close_is_clean_and_close_is_idempotent(self, rig: SourceRig) -> None:
        assert satisfies(rig.source, self.protocol)
        before = threads_now()
        rig.open()
        rig.source.close()
        rig.source.close()
        assert_no_thread_left(before)
        assert_health(rig.source, rig.clock.now())
        self.assert_first_value(rig, rig.source.latest(rig.clock.now()))

    def test_before_any_sample_latest_is_none_and_nothing_raises(self, rig: SourceRig) -> None:
        now_s = rig.clock.now()
        self.assert_first_value(rig, rig.source.latest(now_s))  # not even opened
        assert_health(rig.source, now_s)
        rig.open()
        rig.clock.advance(0.5)
        self.assert_first_value(rig, rig.source.latest(rig.clock.now()))
        assert_health(rig.source, rig.clock.now())

    def test_a_sample_is_stamped_on_the_daemon_clock_at_receipt(self, rig: SourceRig) -> None:
        rig.open()
        for receipt_s in (rig.clock.now() + 1.25, rig.clock.now() + 7.5):
            rig.clock.advance_to(receipt_s)
            rig.emit()
            sample = rig.source.latest(rig.clock.now())
            assert satisfies(sample, self.sample_type)
            assert sample.receive_time_s == receipt_s
            device_time_s = getattr(sample, "device_time_s", None)
            if rig.sender_stamps and isinstance(sample, PoseSample):
                assert device_time_s is not None and device_time_s != receipt_s
        if rig.receives:  # later reads do not restamp what was received
            rig.clock.advance(3.0)
            sample = rig.source.latest(rig.clock.now())
            assert sample is not None and sample.receive_time_s == receipt_s

    def test_health_is_none_or_a_short_word(self, rig: SourceRig) -> None:
        rig.open()
        rig.emit()
        for later_s in (0.0, 0.05, 1.0, 30.0):  # fresh, then ever staler
            assert_health(rig.source, rig.clock.now() + later_s)

    def test_dropped_is_a_count_that_never_decreases(self, rig: SourceRig) -> None:
        has_counter = hasattr(rig.source, "dropped")
        if has_counter:
            assert type(rig.source.dropped) is int and rig.source.dropped == 0
            assert rig.source.last_drop_reason is None
        rig.open()
        rig.emit()
        kept = rig.source.latest(rig.clock.now())
        counts = [adapter_dropped(rig.source)]
        dropped = rig.drop_one()
        counts.append(adapter_dropped(rig.source))
        if dropped:
            assert counts[-1] == counts[0] + 1
            assert type(rig.source.dropped) is int
            assert_short_word(rig.source.last_drop_reason, DROP_REASON_LIMIT)
            assert adapter_drop_reason(rig.source) == rig.source.last_drop_reason
            assert rig.source.latest(rig.clock.now()) is kept  # the bad message changed nothing
        else:
            assert not has_counter  # a backend that can drop a message must be tested dropping one
        rig.emit()
        counts.append(adapter_dropped(rig.source))
        rig.source.close()
        counts.append(adapter_dropped(rig.source))
        assert all(count >= 0 for count in counts) and counts == sorted(counts)
        assert counts[-1] == counts[1]  # valid samples and a close count nothing

    def test_after_close_nothing_more_is_received(self, rig: SourceRig) -> None:
        rig.open()
        rig.emit()
        received = rig.source.latest(rig.clock.now())
        rig.source.close()
        if not rig.receives:  # computed on demand: there is nothing to stop receiving
            assert satisfies(rig.source.latest(rig.clock.now()), self.sample_type)
            return
        rig.clock.advance(1.0)
        for _ in range(3):
            rig.push()
        time.sleep(0.2)
        after = rig.source.latest(rig.clock.now())
        assert after is None or after is received


class BodySourceContract(SourceContract):
    """A :class:`~adapters.base.BodyPoseSource`: poses in W, finite, unit quaternions."""

    protocol = BodyPoseSource
    sample_type = PoseSample

    def test_a_pose_is_finite_in_world_with_a_unit_quaternion(self, rig: SourceRig) -> None:
        rig.open()
        rig.emit()
        sample = rig.source.latest(rig.clock.now())
        assert isinstance(sample, PoseSample)
        position, quat = np.asarray(sample.position_in_world), np.asarray(sample.quat_xyzw)
        assert position.shape == (3,) and quat.shape == (4,)
        assert np.all(np.isfinite(position)) and np.all(np.isfinite(quat))
        assert abs(np.linalg.norm(quat) - 1.0) < 1e-6
        assert rig.expected_position_in_world is not None
        np.testing.assert_allclose(position, rig.expected_position_in_world, atol=rig.position_tolerance_m)
        if rig.sender_stamps:  # the senders' turn about W's z, whatever their own axes
            sign = 1.0 if quat[3] >= 0.0 else -1.0  # q and -q are the same rotation
            np.testing.assert_allclose(sign * quat, QUAT_IN_WORLD_XYZW, atol=1e-6)


class JoystickSourceContract(SourceContract):
    """A :class:`~adapters.base.JoystickSource`: finite deflections in -1..1; silence at rest is no fault."""

    protocol = JoystickSource
    sample_type = JoystickSample

    def test_a_reading_is_a_finite_deflection_and_buttons(self, rig: SourceRig) -> None:
        rig.open()
        rig.emit()
        sample = rig.source.latest(rig.clock.now())
        assert isinstance(sample, JoystickSample)
        deflection = np.asarray(sample.deflection)
        assert deflection.shape == (3,) and np.all(np.isfinite(deflection))
        assert np.all(np.abs(deflection) <= 1.0)
        assert isinstance(sample.buttons, tuple) and all(type(b) is bool for b in sample.buttons)
        if rig.receives:  # the moving sample that was sent, in the device's own axes
            np.testing.assert_allclose(deflection, MOVING_DEFLECTION, atol=0.01)

    def test_silence_at_rest_is_not_a_fault(self, rig: SourceRig) -> None:
        rig.open()
        rig.emit(moving=False)
        rig.clock.advance(60.0)
        assert rig.source.health(rig.clock.now()) is None


class TestSimulatedBody(BodySourceContract):
    make_rig = SimulatedBodyRig


class TestNatNetBody(BodySourceContract):
    make_rig = NatNetRig


class TestHoloLensBody(BodySourceContract):
    make_rig = HoloLensRig


class TestBridgeBody(BodySourceContract):
    make_rig = BridgeBodyRig


class TestSimulatedJoystick(JoystickSourceContract):
    make_rig = SimulatedJoystickRig


class TestSpaceMouseJoystick(JoystickSourceContract):
    make_rig = SpaceMouseRig


class TestBridgeJoystick(JoystickSourceContract):
    make_rig = BridgeJoystickRig


# -- robots --------------------------------------------------------------------------------------

COMMAND_RAD_S = np.array([0.2, -0.3, 0.25, 0.0, -0.2, 0.3, -0.25])


def stream(rig: RobotRig, command: np.ndarray | None, duration_s: float) -> JointFeedback:
    """Run the loop's order for ``duration_s`` [s]: read feedback, send ``command`` (None: nothing)."""
    feedback: JointFeedback = rig.robot.read_feedback(rig.clock.now())
    for _ in range(round(duration_s / TICK_S)):
        if command is not None:
            rig.robot.send_joint_velocities(command, rig.clock.now())
        rig.advance(TICK_S)
        feedback = rig.robot.read_feedback(rig.clock.now())
    return feedback


def joint_travel_rad(before: JointFeedback, after: JointFeedback) -> np.ndarray:
    """Signed travel [rad], each joint's difference taken the short way round (continuous joints wrap)."""
    delta = np.asarray(after.positions_rad) - np.asarray(before.positions_rad)
    return (delta + math.pi) % (2.0 * math.pi) - math.pi


class RobotContract:
    """A :class:`~adapters.base.RobotAdapter`."""

    make_rig: ClassVar[type[RobotRig]]

    @pytest.fixture
    def rig(self) -> Iterator[RobotRig]:
        rig = self.make_rig()
        yield rig
        rig.teardown()

    def test_open_then_close_is_clean_and_close_is_idempotent(self, rig: RobotRig) -> None:
        assert isinstance(rig.robot, RobotAdapter)
        rig.robot.stop()  # safe at any time: before open too
        before = threads_now()
        rig.robot.open()
        rig.robot.close()
        rig.robot.close()
        rig.robot.stop()  # ... and after close
        assert_no_thread_left(before)
        assert np.all(rig.executed_rad_s() == 0.0)

    def test_feedback_has_every_joint_finite_on_the_daemon_clock(self, rig: RobotRig) -> None:
        rig.robot.open()
        rig.advance(0.75)
        feedback = rig.robot.read_feedback(rig.clock.now())
        assert isinstance(feedback, JointFeedback)
        joints = rig.description.joint_count
        assert np.shape(feedback.positions_rad) == (joints,)
        assert np.shape(feedback.velocities_rad_s) == (joints,)
        assert np.all(np.isfinite(feedback.positions_rad)) and np.all(np.isfinite(feedback.velocities_rad_s))
        assert feedback.receive_time_s == rig.clock.now()
        assert feedback.fault is None

    def test_a_commanded_velocity_moves_the_joints_its_way(self, rig: RobotRig) -> None:
        rig.robot.open()
        start = rig.robot.read_feedback(rig.clock.now())
        end = stream(rig, COMMAND_RAD_S, 0.5)
        # What the arm itself holds is the command (the stand-in got it as joint speeds).
        np.testing.assert_allclose(rig.executed_rad_s(), COMMAND_RAD_S, atol=1e-6)
        np.testing.assert_allclose(end.velocities_rad_s, COMMAND_RAD_S, atol=0.01)
        travel = joint_travel_rad(start, end)
        moving = COMMAND_RAD_S != 0.0
        ideal = COMMAND_RAD_S * 0.5
        assert np.all(np.sign(travel[moving]) == np.sign(COMMAND_RAD_S[moving]))
        assert np.all(np.abs(travel[moving]) > 0.7 * np.abs(ideal[moving]))
        assert np.all(np.abs(travel[moving]) < 1.05 * np.abs(ideal[moving]))
        assert np.all(np.abs(travel[~moving]) < 1e-6)

    def test_stop_brings_the_joints_to_rest(self, rig: RobotRig) -> None:
        rig.robot.open()
        stream(rig, COMMAND_RAD_S, 0.25)
        stops = rig.stops_received()
        rig.robot.send_joint_velocities(COMMAND_RAD_S, rig.clock.now())  # pending: the stop must win
        rig.robot.stop()
        assert rig.stops_received() == stops + 1
        assert np.all(rig.executed_rad_s() == 0.0)
        settled = stream(rig, None, 0.2)
        later = stream(rig, None, 0.2)
        assert np.all(np.abs(later.velocities_rad_s) < 1e-3)
        assert np.all(np.abs(joint_travel_rad(settled, later)) < 1e-3)
        rig.robot.stop()  # more than once
        assert rig.stops_received() == stops + 2

    @pytest.mark.parametrize("length", [6, 8, 0])
    def test_a_wrong_length_command_is_refused(self, rig: RobotRig, length: int) -> None:
        rig.robot.open()
        stream(rig, COMMAND_RAD_S, 0.1)
        before = rig.robot.read_feedback(rig.clock.now())
        with pytest.raises(rig.wrong_length_error):
            rig.robot.send_joint_velocities(np.full(length, 0.5), rig.clock.now())
        # Nothing of it reaches the arm: it holds the last good command, or is stopped.
        held = rig.executed_rad_s()
        assert np.allclose(held, COMMAND_RAD_S) or np.all(held == 0.0)
        after = stream(rig, None, 0.1)
        assert np.all(np.isfinite(after.positions_rad))
        assert np.all(np.abs(after.velocities_rad_s) <= np.abs(COMMAND_RAD_S) + 1e-6)
        assert after.receive_time_s > before.receive_time_s


class TestFakeRobot(RobotContract):
    make_rig = FakeRobotRig


class TestKortexRobot(RobotContract):
    make_rig = KortexRig
