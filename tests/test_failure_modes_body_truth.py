"""Failure modes: a body source that says it is not tracked, a sender's frame counter, and the state's word.

Issue 8, items 2, 3, 5 (the state's part) and 6, each run against the real loop (``Daemon.run`` on a
simulated clock, see ``failure_helpers``) with the body source a real adapter over real Zenoh or
UDP where the case lives there:

- A source that reports itself unhealthy ages like a silent one, whatever adapter it is: a bridge
  that keeps sending samples flagged ``health: "occluded"`` (or ``"missing"``) stops after the
  decelerate limit, is exactly zero by the zero limit, latches, and does not move when the flag
  clears until a re-arm; so does a NatNet occlusion and a scripted source that keeps handing out
  new samples under a health report. The read order (``latest()`` before ``health()``) is checked
  by a property: the age never counts from a sample newer than the newest healthy one.
- The jump filter is bounded by what a body can do in the time elapsed on the daemon clock, with a
  cap (``daemon.sense.body_guard.jump_allowance``): a sender that inflates its frame counter (+10,
  +5) with a 40 cm / 24 cm jump is rejected and the desired point never leaps, while a genuine
  fast motion over several frames of a slow sender is followed; a property shows the bound
  whatever the frame numbers.
- ``sources.body.state`` is never ``fresh`` while ``health`` reports a problem (it is
  ``unhealthy``, then ``zero`` by age), and ``sources.*.last_drop_reason`` names the newest drop.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from kit.failure_helpers import BridgeRig, LoopRun, MotiveRig, ScriptedBody, loopback_config, setter
from kit.safety_helpers import SettableBodySource, SettableJoystickSource
from test_failure_modes_inputs import (
    EPS,
    TICK_S,
    arm_replies,
    assert_at_tick,
    assert_latched_until_rearm,
    assert_moving,
    assert_reanchored,
    assert_stop_then_zero,
    stop_window,
    zenoh_required,
)

from adapters.base import JoystickSample, PoseSample
from adapters.joystick_mapping import JoystickMappingConfig
from adapters.natnet.fake_motive import FakeMotiveServer
from common.arrays import FloatArray
from daemon.config.safety import AgeLimits, SafetyConfig
from daemon.sense.input_frame import InputFrame, LiveInputs
from daemon.sense.input_guard import BodySampleGuard, jump_allowance
from protocol.samples import BodySampleMessage, encode_sample
from protocol.state import StateMessage

pytestmark = pytest.mark.slow  # simulated loop runs, Zenoh and UDP rigs, hypothesis

LIMITS = AgeLimits()  # the defaults: 50 ms / 100 ms / 1 s
DESIRED_STEP_BOUND_M = 0.003  # the thorax paths here move the desired point ~0.5 mm a tick


# -- rigs and helpers -------------------------------------------------------------------------------


@pytest.fixture
def endpoint() -> str:
    from kit.zenoh_loopback import loopback_endpoint

    return loopback_endpoint()


@pytest.fixture
def motive() -> Iterator[FakeMotiveServer]:
    with FakeMotiveServer() as server:
        yield server


@dataclass(frozen=True)
class Sent:
    """One body sample message the sender published (daemon time of the tick, what it said)."""

    t_s: float
    frame_number: int
    position_in_world: FloatArray
    health: str | None


class SenderRig(BridgeRig):
    """A :class:`BridgeRig` whose sender also sets what the daemon cannot check in a message.

    Attributes:
        health: the bridge's health flag sent with every message (None: healthy).
        frame_step: how much the frame counter grows per message (a sender may put anything there).
        spikes: ``(offset_in_world, frame_step)`` for the next messages, one each: a one-frame jump.
        send_every: publish on every n-th tick only (a slower sender).
        sent: every message published.
    """

    def __init__(self, endpoint: str, run: LoopRun) -> None:
        self.health: str | None = None
        self.frame_step = 1
        self.spikes: list[tuple[FloatArray, int]] = []
        self.send_every = 1
        self.sent: list[Sent] = []
        self._ticks = 0
        super().__init__(endpoint, run)

    def feed(self, now_s: float) -> None:
        self._ticks += 1
        if not self.streaming or self._publisher is None or self._ticks % self.send_every:
            return
        position = np.asarray(self.path.position_at(now_s), dtype=np.float64)
        step = self.frame_step
        if self.spikes:
            offset, step = self.spikes.pop(0)
            position = position + offset
        self.frame_number += step
        self.t_sender_s += 0.005
        message = BodySampleMessage(
            t_sender_s=self.t_sender_s,
            frame_number=self.frame_number,
            position_in_world=(float(position[0]), float(position[1]), float(position[2])),
            quat_xyzw=(0.0, 0.0, 0.0, 1.0),
            health=self.health,
        )
        self.sent.append(Sent(now_s, self.frame_number, position, self.health))
        garbage, self.garbage = self.garbage, []
        self.publish([encode_sample(message), *garbage], valid=1)


@dataclass
class BurstPath:
    """A thorax that stands at ``start_in_world``, moves at ``velocity_in_world_m_s`` during
    [``from_s``, ``until_s``] and stands again (identity orientation)."""

    start_in_world: FloatArray
    velocity_in_world_m_s: FloatArray
    from_s: float
    until_s: float

    def position_at(self, t_s: float) -> FloatArray:
        moving_s = min(max(t_s - self.from_s, 0.0), self.until_s - self.from_s)
        return np.asarray(self.start_in_world + self.velocity_in_world_m_s * moving_s)


def desired_steps_m(states: list[StateMessage]) -> list[float]:
    """Tick-to-tick moves of the desired point while armed or stopping [m] (once stopped the display
    shows the effector, a change of what is shown, not a motion)."""
    moving = [s for s in states if s.status in ("armed", "stopping")]
    return [
        float(np.linalg.norm(np.subtract(b.desired_position_in_world, a.desired_position_in_world)))
        for a, b in itertools.pairwise(moving)
        if b.seq == a.seq + 1
    ]


def assert_flagged_source_ages_like_silence(
    run: LoopRun, flagged_s: float, cleared_s: float, rearm_s: float, health: str
) -> None:
    """The shared verdict of the unhealthy-source tests: flagged after the tick at ``flagged_s`` (its
    last healthy sample), cleared after ``cleared_s``, re-armed at ``rearm_s``."""
    limits = run.daemon.config.inputs.body_age_limits
    assert_moving(run, flagged_s - EPS)
    began, ended = stop_window(run, flagged_s + EPS)
    assert began.status == "stopping" and began.stop_reason == f"body_{health}"
    assert_at_tick(began.t, flagged_s + limits.decelerate_s)  # the decelerate limit, as for silence
    assert f"body_{health}" in began.reasons
    # A ramp that only goes down (its shape is the stop profile's), exactly zero by the zero limit.
    cut_s = flagged_s + limits.zero_s
    ramp = np.max(np.abs(run.tap.commands(began.t - TICK_S, ended.t)), axis=1)
    assert len(ramp) >= 2 and np.all(np.diff(ramp) <= EPS), ramp
    assert ended.t <= cut_s + TICK_S + EPS, "exactly zero by the zero limit"
    assert not np.any(run.tap.commands(cut_s + TICK_S + EPS, rearm_s - EPS)), "zero after the zero limit"
    assert ended.status == "disarmed" and ended.stop_reason == f"body_{health}"
    assert_stop_then_zero(run, ended, rearm_s)
    # Latched: the flag clears, fresh samples come, and nothing moves until the re-arm.
    assert_latched_until_rearm(run, ended.t, rearm_s)
    assert run.between(cleared_s + 0.1, rearm_s)[-1].sources.body.state == "fresh"
    assert [(accepted, reason) for _, accepted, reason in arm_replies(run)] == [
        (True, None),
        (False, f"body_{health}"),  # while flagged
        (False, "body_acquiring"),  # cleared, but fewer than reacquire_frames since
        (True, None),
    ]
    assert_reanchored(run, rearm_s)


def assert_never_fresh_while_unhealthy(states: list[StateMessage], zero_s: float) -> int:
    """Every state whose body health reports a problem shows no pose and a state that is not usable:
    ``unhealthy`` while its last good sample is at most ``zero_s`` old (``zero`` already if a stop
    made the guard forget it), ``zero`` / ``lost`` once older, never ``fresh`` or ``decelerate``;
    returns how many such states there were."""
    flagged = [s for s in states if s.sources.body.health is not None]
    for state in flagged:
        body = state.sources.body
        assert body.state not in ("fresh", "decelerate"), (state.t, body)
        assert state.body_pose_in_world is None, state.t
        if body.age_s is None or body.age_s > zero_s:
            assert body.state in ("zero", "lost", "acquiring", "missing"), (state.t, body)
    return len(flagged)


# == item 2: a source that says it is not tracked ages like a silent one ===========================


@zenoh_required
@pytest.mark.parametrize("health", ["occluded", "missing"])
def test_a_bridge_that_flags_its_samples_stops_latches_and_needs_a_rearm(endpoint: str, health: str) -> None:
    with LoopRun.start(BridgeRig.config(endpoint)) as run:
        rig = SenderRig(endpoint, run)
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "health", health))  # from the next tick on, every sample is flagged
        run.arm_at(1.2)
        run.at(1.3, setter(rig, "health", None))
        run.arm_at(1.32)
        run.arm_at(1.45)
        run.run(1.6)
        rig.lose_peer()

        flagged = [s for s in rig.sent if s.health is not None]
        assert len(flagged) >= 55 and all(1.0 < s.t_s <= 1.3 + EPS for s in flagged), (
            "the samples kept coming"
        )
        last_healthy = max(s.frame_number for s in rig.sent if s.t_s <= 1.0 + EPS)
        for state in run.between(1.0 + TICK_S, 1.3):
            assert state.sources.body.frame_number == last_healthy, "no flagged sample is used"
            assert state.sources.body.age_s == pytest.approx(state.t - 1.0, abs=1e-9)
        assert_flagged_source_ages_like_silence(run, 1.0, 1.3, 1.45, health)
        zero_s = run.daemon.config.inputs.body_age_limits.zero_s
        assert assert_never_fresh_while_unhealthy(run.states, zero_s) >= 55
        assert run.first(lambda s: True, from_s=1.0 + 1.5 * TICK_S).sources.body.state == "unhealthy"


def test_natnet_occlusion_ages_the_same_way_and_its_state_is_never_fresh(motive: FakeMotiveServer) -> None:
    run = LoopRun.start(MotiveRig.config(motive))
    with run:
        rig = MotiveRig(motive, run)
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "tracking_valid", False))
        run.arm_at(1.2)
        run.at(1.3, setter(rig, "tracking_valid", True))
        run.arm_at(1.32)
        run.arm_at(1.45)
        run.run(1.6)

        assert_flagged_source_ages_like_silence(run, 1.0, 1.3, 1.45, "occluded")
        # Item 6: for the first 50 ms of the occlusion the state said "fresh"; now it says what is
        # usable: "unhealthy" while the last good frame is young, then "zero" by age.
        zero_s = run.daemon.config.inputs.body_age_limits.zero_s
        assert assert_never_fresh_while_unhealthy(run.states, zero_s) >= 55
        words = [s.sources.body.state for s in run.between(1.0 + 1.5 * TICK_S, 1.3)]
        assert words[0] == "unhealthy" and words[-1] == "zero"
        assert words == sorted(words, key=["unhealthy", "zero"].index), "unhealthy, then zero by age"


def test_a_brief_natnet_occlusion_is_unhealthy_not_fresh_and_does_not_stop(motive: FakeMotiveServer) -> None:
    run = LoopRun.start(MotiveRig.config(motive))
    with run:
        rig = MotiveRig(motive, run)
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "tracking_valid", False))
        run.at(1.0 + 4 * TICK_S, setter(rig, "tracking_valid", True))  # 20 ms < the 50 ms limit
        run.run(1.3)

        assert run.statuses(0.25, 1.3 - TICK_S) == ["armed"], "a brief occlusion is no stop"
        occluded = [s for s in run.states if s.sources.body.health == "occluded"]
        assert len(occluded) >= 3
        assert all(s.sources.body.state == "unhealthy" and s.body_pose_in_world is None for s in occluded)
        assert all(s.sources.body.state == "fresh" for s in run.between(1.0 + 7 * TICK_S, 1.3 - TICK_S))


def test_any_source_that_keeps_sending_under_a_health_report_ages_like_a_silent_one() -> None:
    """The rule lives in the stage every body source goes through, not in an adapter: a source that
    hands out a new sample every tick while its health() says ``occluded`` is judged by its last
    healthy sample."""
    with LoopRun.start(loopback_config("body"), body=ScriptedBody) as run:
        body = run.body  # the simulated participant, new samples each tick
        run.arm_at(0.3)
        run.at(1.0, setter(body, "health_reason", "occluded"))
        run.arm_at(1.2)
        run.at(1.3, setter(body, "health_reason", None))
        run.arm_at(1.32)
        run.arm_at(1.45)
        run.run(1.6)

        # health() is read after latest(): the sample read by the tick at 1.0 + TICK is already under
        # the report; the last healthy one is the tick at 1.0's.
        assert_flagged_source_ages_like_silence(run, 1.0, 1.3, 1.45, "occluded")
        assert assert_never_fresh_while_unhealthy(run.states, LIMITS.zero_s) >= 55


# -- the read order, as a property -------------------------------------------------------------------


@dataclass
class RacingBodySource:
    """A body source like the bridged one: one mailbox holds the newest (sample, flag); ``latest()``
    and ``health()`` read it separately, and messages may arrive before either read.

    ``arrivals[(tick, call)]`` lists the flags of messages that arrive just before that call
    (``call`` 0: ``latest()``, 1: ``health()``) in tick ``tick``; each message gets a receive stamp
    later than the one before and not after the tick's time.
    """

    arrivals: dict[tuple[int, int], list[str | None]]
    tick: int = 0
    delivered: list[tuple[PoseSample, str | None]] = field(default_factory=list)
    _box: tuple[PoseSample, str | None] | None = None

    def open(self) -> None: ...

    def close(self) -> None: ...

    def _deliver(self, call: int) -> None:
        now_s = self.tick * TICK_S
        flags = self.arrivals.get((self.tick, call), [])
        for index, flag in enumerate(flags):
            receive_s = now_s - TICK_S + (call * 4 + index + 1) * TICK_S / 16  # increasing, <= now
            sample = PoseSample(
                np.array([0.5, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]), receive_s, None, None
            )
            self._box = (sample, flag)
            self.delivered.append(self._box)

    def latest(self, now_s: float) -> PoseSample | None:
        self._deliver(0)
        return None if self._box is None else self._box[0]

    def health(self, now_s: float) -> str | None:
        self._deliver(1)
        return "no_bridge" if self._box is None else self._box[1]


def live_inputs(body: Any, joystick: Any = None, reacquire_frames: int = 2) -> LiveInputs:
    return LiveInputs(
        body,
        joystick if joystick is not None else SettableJoystickSource(),
        JoystickMappingConfig(),
        LIMITS,
        AgeLimits(decelerate_s=0.1, zero_s=0.15, lost_s=1.0),
        SafetyConfig(reacquire_frames=reacquire_frames),
    )


ARRIVALS = st.dictionaries(
    st.tuples(st.integers(0, 59), st.integers(0, 1)),
    st.lists(st.sampled_from([None, None, "occluded", "missing"]), min_size=1, max_size=3),
    max_size=80,
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(arrivals=ARRIVALS)
def test_the_age_never_counts_from_a_sample_newer_than_the_newest_healthy_one(
    arrivals: dict[tuple[int, int], list[str | None]],
) -> None:
    """However messages interleave with the two reads, the sample the body's age counts from was
    received no later than the newest healthy message: a flagged sample is used only when a healthy
    one had already arrived after it (reading health() first would break this)."""
    source = RacingBodySource(arrivals)
    inputs = live_inputs(source)
    for tick in range(60):
        source.tick = tick
        frame = inputs.read(tick * TICK_S)
        healthy = [sample.receive_time_s for sample, flag in source.delivered if flag is None]
        used = frame.body.sample
        if used is not None:
            assert healthy and used.receive_time_s <= max(healthy), (tick, used, source.delivered)
        if frame.body_health is not None:
            assert frame.body_state != "fresh" and frame.body_pose_in_world is None


# == item 3: the jump bound is the daemon's time, not the sender's counter ============================


@zenoh_required
def test_an_inflated_frame_counter_buys_no_jump_and_the_desired_point_never_leaps(endpoint: str) -> None:
    with LoopRun.start(BridgeRig.config(endpoint)) as run:
        rig = SenderRig(endpoint, run)
        run.arm_at(0.2)
        spikes = {1.0: (np.array([0.4, 0.0, 0.0]), 10), 1.1: (np.array([0.0, -0.24, 0.0]), 5)}
        for t_s, spike in spikes.items():  # sent by the tick at t_s, read by the next one
            run.at(t_s - TICK_S, lambda spike=spike: rig.spikes.append(spike))
        run.at(1.2 - TICK_S, lambda: rig.garbage.append(b'{"schema_version": 1, "position_in_world": '))
        run.run(1.3)
        rig.lose_peer()

        assert run.statuses(0.25, 1.3 - TICK_S) == ["armed"], "a one-frame jump is no stop"
        for t_s in spikes:
            spiked = run.first(lambda s: True, from_s=t_s + TICK_S / 2)
            before = run.first(lambda s: True, from_s=t_s - TICK_S / 2)
            assert spiked.sources.body.dropped == before.sources.body.dropped + 1
            assert spiked.sources.body.last_drop_reason == "jump"
            assert spiked.body_pose_in_world == before.body_pose_in_world, "the last good sample is held"
            assert spiked.sources.body.frame_number == before.sources.body.frame_number
        assert run.pipeline.inputs.body_guard.update(None, run.states[-1].t).dropped["jump"] == 2
        # A payload the adapter drops is newer than the jumps: the state names the adapter's reason.
        after_garbage = run.first(lambda s: True, from_s=1.2 + TICK_S / 2)
        assert rig.source.last_drop_reason is not None
        assert after_garbage.sources.body.last_drop_reason == rig.source.last_drop_reason != "jump"
        assert run.first(lambda s: True, from_s=1.2 - TICK_S / 2).sources.body.last_drop_reason == "jump"
        # The desired point never leaps: it moves as the slow thorax does, tick after tick.
        steps = desired_steps_m(run.between(0.3))
        assert steps and max(steps) < DESIRED_STEP_BOUND_M, max(steps)
        # The counter jumped by 10 and 5, and the frames after the spikes are used again.
        last_armed = [s for s in run.states if s.status == "armed"][-1]
        sent_before = [m for m in rig.sent if m.t_s < last_armed.t - TICK_S / 2][-1]
        assert last_armed.sources.body.frame_number == sent_before.frame_number
        assert last_armed.sources.body.state == "fresh"


@zenoh_required
def test_a_lasting_jump_with_an_inflated_counter_is_rejected_frame_after_frame_and_stops(
    endpoint: str,
) -> None:
    with LoopRun.start(BridgeRig.config(endpoint)) as run:
        rig = SenderRig(endpoint, run)
        limits = run.daemon.config.inputs.body_age_limits

        def swap() -> None:  # from the next message on: 24 cm away, the counter +5 a message
            rig.path.offset_in_world = np.array([0.0, 0.24, 0.0])
            rig.frame_step = 5

        run.arm_at(0.2)
        run.at(1.0 - TICK_S, swap)  # the last good message goes out at 1.0 - TICK_S
        run.run(1.4)
        rig.lose_peer()

        assert_moving(run, 0.99)
        began, ended = stop_window(run, 1.0)
        assert began.status == "stopping" and began.stop_reason == "body_stale"
        assert_at_tick(began.t, 1.0 - TICK_S + limits.decelerate_s)
        for state in run.between(1.0 + TICK_S / 2, began.t - TICK_S):
            assert state.sources.body.last_drop_reason == "jump"
        rejected = [s.sources.body.dropped for s in run.between(1.0, began.t)]
        assert rejected[-1] - rejected[0] == len(rejected) - 1, "each swapped frame is rejected"
        steps = desired_steps_m(run.between(0.3))
        assert max(steps) < DESIRED_STEP_BOUND_M, "the desired point never leaps to the swapped body"
        assert ended.status == "disarmed"
        assert_latched_until_rearm(run, ended.t, 1.4)


@zenoh_required
def test_a_genuine_fast_motion_of_a_slow_sender_is_followed(endpoint: str) -> None:
    """A 33 Hz sender (every 30 ms) and a trunk at 1.8 m/s: 5.4 cm a frame, beyond the 5 cm that
    frames received together may differ by, within what a body does in 30 ms (5 + 6 cm): followed."""
    with LoopRun.start(BridgeRig.config(endpoint)) as run:
        rig = SenderRig(endpoint, run)
        rig.send_every = 6
        start = rig.path.start_in_world
        rig.path = BurstPath(start, np.array([0.0, 1.8, 0.0]), 1.0, 1.1)
        run.arm_at(0.6)  # ten frames 30 ms apart re-acquire the body first
        run.run(1.4)
        rig.lose_peer()

        assert run.statuses(0.65, 1.4 - TICK_S) == ["armed"]
        assert sum(1 for s in rig.sent if 1.0 < s.t_s <= 1.1 + EPS) >= 3
        steps = [
            float(np.linalg.norm(b.position_in_world - a.position_in_world))
            for a, b in itertools.pairwise(rig.sent)
        ]
        assert max(steps) > SafetyConfig().jump_position_m, "test set-up: steps beyond the base"
        final = [s for s in run.states if s.status == "armed"][-1]
        assert final.sources.body.dropped == 0 and final.sources.body.last_drop_reason is None
        for sent in (s for s in rig.sent if 0.65 < s.t_s < final.t):  # once armed, every frame used as sent
            used = run.first(lambda s: True, from_s=sent.t_s + TICK_S / 2)
            assert used.sources.body.frame_number == sent.frame_number
            assert used.body_pose_in_world is not None
            np.testing.assert_allclose(used.body_pose_in_world.position, sent.position_in_world, atol=1e-12)
        # The desired point followed the body's 18 cm.
        before = run.first(lambda s: True, from_s=0.99)
        moved = np.subtract(final.desired_position_in_world, before.desired_position_in_world)
        assert moved[1] == pytest.approx(0.18, abs=0.01)


@st.composite
def body_stream(draw: st.DrawFn) -> list[tuple[float, FloatArray, float, int | None]]:
    """(receive time [s], position [m], turn about z [deg], frame number) of each sample: steps of
    every size in every time, frame numbers anything a sender likes."""
    samples = []
    t_s, position, angle_deg = 0.0, np.array([0.0, 0.0, 1.0]), 0.0
    for _ in range(draw(st.integers(2, 30))):
        t_s += draw(st.sampled_from([0.0002, 0.001, 0.005, 0.01, 0.02, 0.04, 0.08, 0.12]))
        direction = np.array(draw(st.tuples(*[st.floats(-1.0, 1.0)] * 3)))
        norm = float(np.linalg.norm(direction))
        size_m = draw(st.sampled_from([0.0, 0.01, 0.04, 0.06, 0.1, 0.14, 0.2, 0.4]))
        if norm > 1e-6:
            position = position + direction / norm * size_m
        angle_deg += draw(st.sampled_from([0.0, 10.0, 25.0, 35.0, 50.0, 70.0, -40.0]))
        frame = draw(st.one_of(st.none(), st.integers(0, 2**31)))
        samples.append((t_s, position, angle_deg, frame))
    return samples


def turn_about_z(angle_deg: float) -> FloatArray:
    half = math.radians(angle_deg) / 2.0
    return np.array([0.0, 0.0, math.sin(half), math.cos(half)])


def accepted_indices(samples: list[tuple[float, FloatArray, float, int | None]], honest: bool) -> list[int]:
    """Which samples the guard accepted (made its reference), fed one a tick; ``honest``: with the
    sender's frame numbers replaced by a counter that grows by one a sample."""
    guard = BodySampleGuard(SafetyConfig(reacquire_frames=2), LIMITS)
    accepted: list[int] = []
    reference: PoseSample | None = None
    for index, (t_s, position, angle_deg, frame) in enumerate(samples):
        number = index if honest else frame
        result = guard.update(PoseSample(position.copy(), turn_about_z(angle_deg), t_s, None, number), t_s)
        if result.sample is not None and result.sample is not reference:
            accepted.append(index)
        reference = result.sample if result.sample is not None else reference
    return accepted


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(samples=body_stream())
def test_an_accepted_sample_is_within_what_a_body_does_in_the_time_elapsed(
    samples: list[tuple[float, FloatArray, float, int | None]],
) -> None:
    """Whatever the frame numbers: an accepted sample lies within min(jump_position_m +
    max_body_speed_m_s * dt, jump_position_cap_m) of the previous accepted one (and turned within
    the angle's rule), dt between their receive stamps, while the source is tracked; and the frame
    numbers change no verdict at all: an honest counter gets the same ones."""
    safety = SafetyConfig(reacquire_frames=2)
    guard = BodySampleGuard(safety, LIMITS)
    previous: PoseSample | None = None
    for t_s, position, angle_deg, frame in samples:
        result = guard.update(PoseSample(position.copy(), turn_about_z(angle_deg), t_s, None, frame), t_s)
        out = result.sample
        if out is None or out is previous:  # nothing usable, or the reference held
            continue
        if previous is not None:
            elapsed_s = out.receive_time_s - previous.receive_time_s
            if elapsed_s <= LIMITS.zero_s:  # tracked: the jump rule applied (else re-acquired)
                allowed_m, allowed_deg = jump_allowance(safety, elapsed_s)
                assert allowed_m <= safety.jump_position_cap_m and allowed_deg <= safety.jump_angle_cap_deg
                step_m = float(np.linalg.norm(out.position_in_world - previous.position_in_world))
                cos_half = min(abs(float(np.dot(out.quat_xyzw, previous.quat_xyzw))), 1.0)
                assert step_m <= allowed_m + 1e-12, (step_m, allowed_m, elapsed_s, frame)
                assert math.degrees(2.0 * math.acos(cos_half)) <= allowed_deg + 1e-9
        previous = out
    assert accepted_indices(samples, honest=False) == accepted_indices(samples, honest=True)


# == item 6 and the state's last drop reason, at the seam ============================================


def test_the_body_state_is_the_usable_now_state() -> None:
    source = SettableBodySource()
    inputs = live_inputs(source)

    def read(t_s: float, new: bool = True) -> InputFrame:
        if new:
            source.sample = PoseSample(np.array([0.5, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]), t_s)
        return inputs.read(t_s)

    assert read(0.0).body_state == "acquiring" and read(0.01).body_state == "fresh"
    source.health_text = "occluded"
    occluded = read(0.02)  # a new sample under the report: consumed unused
    assert (occluded.body.state, occluded.body_state) == ("fresh", "unhealthy")
    assert occluded.body.age_s == pytest.approx(0.01)
    assert occluded.body_pose_in_world is None and occluded.reasons == ("body_occluded",)
    assert read(0.07, new=False).body_state == "unhealthy"  # decelerate by age: not usable either
    assert read(0.12).body_state == "zero"  # beyond zero_s of the last healthy sample
    source.health_text = None
    assert read(0.13).body_state == "acquiring", "the source is re-acquired after the report"
    assert read(0.14).body_state == "fresh"


class DroppingBodySource(SettableBodySource):
    """A settable body source with the adapter counters: ``dropped`` and ``last_drop_reason``."""

    dropped = 0
    last_drop_reason: object = None


def test_the_last_drop_reason_is_the_newest_of_the_adapters_and_the_guards() -> None:
    source = DroppingBodySource()
    joystick = SettableJoystickSource()
    inputs = live_inputs(source, joystick)

    def read(t_s: float, x_m: float = 0.5) -> InputFrame:
        source.sample = PoseSample(np.array([x_m, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]), t_s)
        return inputs.read(t_s)

    assert read(0.0).body_last_drop_reason is None and read(0.01).body_last_drop_reason is None
    source.dropped, source.last_drop_reason = 1, "wrong_type:position_in_world"
    assert read(0.02).body_last_drop_reason == "wrong_type:position_in_world"
    assert read(0.03, x_m=0.9).body_last_drop_reason == "jump"  # the guard's, newer
    assert read(0.04).body_last_drop_reason == "jump", "an accepted sample does not clear it"
    source.dropped, source.last_drop_reason = 2, "unity_\x00default\u00e9"
    assert read(0.05).body_last_drop_reason == "unity_?default?"  # printable ASCII only
    source.dropped, source.last_drop_reason = 3, None
    assert read(0.06).body_last_drop_reason == "unknown", "counted, but the adapter gave no reason"
    joystick.sample = JoystickSample(np.array([math.nan, 0.0, 0.0]), (), 0.07)
    frame = read(0.07)
    assert frame.joystick_last_drop_reason == "non_finite" and frame.body_last_drop_reason == "unknown"
