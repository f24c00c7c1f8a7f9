"""Failure modes 1 to 9 of the safety catalogue, each injected into the RUNNING loop.

Every test runs ``Daemon.run`` on a :class:`SimulatedClock` (the real fixed-rate loop, the real
pipeline, the fake robot behind a recording tap) and injects its fault from the loop's ``on_tick``
callback at a chosen daemon time, while the arm is armed and moving. Where a real-protocol fake
exists the body or joystick is the real adapter: NatNet over UDP from a fake Motive, the HoloLens
subscriber over Zenoh from a fake headset, the bridged input over Zenoh from a bridge session, the
SpaceMouse adapter over stand-in HID devices (pyspacemouse's own parser). Otherwise a scripted
wrapper around the simulated participant's source corrupts what the loop reads.

Mapping (failure mode -> tests):

1. body marker occluded / missing from the frame:
   ``test_fm01_natnet_body_lost_stops_latches_and_reanchors`` (occluded, missing),
   ``test_fm01_source_without_new_samples_ramps_then_zero_then_latches``,
   ``test_fm01_brief_natnet_occlusion_under_the_stale_limit_does_not_stop``,
   ``test_fm01_natnet_occlusion_stop_ramps_within_the_stop_deceleration``
2. body pose stale (Motive paused, network down):
   ``test_fm02_motive_paused_stops_showing_age_and_last_frame``
3. NaN / inf in an input or produced internally:
   ``test_fm03_non_finite_body_samples_are_dropped_counted_and_never_reach_the_robot``,
   ``test_fm03_a_lasting_nan_stream_is_a_stale_body_and_a_controlled_stop``,
   ``test_fm03_natnet_nan_frame_is_dropped_and_counted``,
   ``test_fm03_non_finite_joystick_deflection_is_dropped_and_counted``,
   ``test_fm03_non_finite_internal_result_is_a_fault_and_a_stop``,
   ``test_fm03_non_finite_internal_result_stop_ramps``,
   ``test_fm03_non_finite_effector_pose_never_reaches_the_state_message``
4. quaternion zero / not unit / sign flipped:
   ``test_fm04_bad_quaternions_are_rejected_and_near_unit_ones_normalised``,
   ``test_fm04_sign_flip_every_other_frame_makes_no_spike``
5. tracking jump / marker swap:
   ``test_fm05_single_frame_jump_is_rejected_and_the_last_good_sample_held``,
   ``test_fm05_lasting_marker_swap_goes_stale_stops_and_reacquires_where_it_is``
6. SpaceMouse unplugged mid-motion / stuck value:
   ``test_fm06_spacemouse_unplugged_mid_motion_stops_and_resumes_only_from_rest``,
   ``test_fm06_stuck_spacemouse_value_stops_and_resumes_only_from_rest``,
   ``test_fm06_stuck_spacemouse_value_is_exactly_zero_beyond_the_zero_age``
7. HoloLens stream lost / world re-localised:
   ``test_fm07_hololens_stream_lost_stops_and_latches``,
   ``test_fm07_hololens_relocalization_stops_using_it_and_latches``,
   ``test_fm07_hololens_relocalization_stop_ramps``
8. Zenoh peer lost / restarted / burst of delayed messages:
   ``test_fm08_bridge_peer_lost_then_restarted_needs_fresh_data_and_a_rearm``,
   ``test_fm08_a_delayed_burst_counts_as_its_newest_sample_only``,
   ``test_fm08_a_burst_after_a_stop_neither_resumes_nor_reacquires``
9. malformed, truncated, oversized messages:
   ``test_fm09_malformed_natnet_packets_are_dropped_and_never_keep_the_body_alive``,
   ``test_fm09_malformed_headset_payloads_are_dropped_and_never_keep_the_body_alive``,
   ``test_fm09_malformed_bridge_payloads_are_dropped_and_never_keep_the_body_alive``

"""

from __future__ import annotations

import importlib.util
import json
import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from kit.failure_helpers import (
    BridgeRig,
    HeadsetRig,
    LoopRun,
    MotiveRig,
    ScriptedBody,
    ScriptedJoystick,
    edit_once,
    loopback_config,
    setter,
    speed,
)

from adapters import registry
from adapters.base import JoystickSample, PoseSample
from adapters.natnet.fake_motive import FakeMotiveServer
from adapters.natnet.packets import MessageId, encode_frame_of_data, encode_packet
from adapters.registry import AdapterContext
from common.rotations import RigidPose
from daemon.config.models import Config
from protocol.codec import MAX_PAYLOAD_BYTES
from protocol.state import StateMessage, decode_state, encode_state

pytestmark = pytest.mark.slow  # simulated loop runs, Zenoh and UDP rigs

SIGNALLING_NAN = struct.unpack("<d", struct.pack("<Q", 0x7FF0000000000001))[0]
TICK_S = 0.005  # the default 200 Hz loop
EPS = 1e-9


zenoh_required = pytest.mark.skipif(
    importlib.util.find_spec("zenoh") is None, reason="the Zenoh bindings are not installed"
)


# -- reading a run ----------------------------------------------------------------------------------


def stop_window(run: LoopRun, injected_s: float) -> tuple[StateMessage, StateMessage]:
    """The first tick at or after ``injected_s`` that is not armed, and the first that is stopped."""
    began = run.first(lambda s: s.status != "armed", from_s=injected_s)
    ended = run.first(lambda s: s.status in ("disarmed", "fault"), from_s=began.t)
    return began, ended


def assert_at_tick(t_s: float, expected_s: float, late_ticks: int = 1) -> None:
    """``t_s`` is the tick at ``expected_s`` [s] or up to ``late_ticks`` later (an age equal to a limit
    may or may not exceed it by float rounding; a fault noticed by a reader thread lags a tick)."""
    assert expected_s - 1e-6 <= t_s <= expected_s + late_ticks * TICK_S + 1e-6, (t_s, expected_s)


def largest_step_rad_s(commands: np.ndarray) -> float:
    """Largest change of any joint's command from one tick to the next [rad/s]."""
    if len(commands) < 2:
        return 0.0
    return float(np.max(np.abs(np.diff(commands, axis=0))))


def ramp_step_bound_rad_s(run: LoopRun, start_rad_s: np.ndarray, began_s: float, deadline_s: float) -> float:
    """The largest per-tick step of a stop against an input's zero deadline (daemon.limit.stop_profile):
    the decrement of the straight line from the last armed command ``start_rad_s`` (one tick before
    ``began_s``) to zero at ``deadline_s`` [s], or the stop deceleration's step if that is steeper."""
    decel = run.daemon.config.safety.stop_deceleration_rad_s2
    needed = float(np.abs(start_rad_s).max()) / (deadline_s - (began_s - TICK_S))
    return max(decel, needed) * TICK_S * (1 + 1e-6) + EPS


def assert_moving(run: LoopRun, at_s: float, at_least_rad_s: float = 0.02) -> None:
    state = run.first(lambda s: True, from_s=at_s)
    assert state.status == "armed", f"not armed at {at_s}: {state.status} {state.stop_reason}"
    assert speed(state) > at_least_rad_s, f"the arm is not moving at {at_s} ({speed(state)} rad/s)"


def assert_stop_then_zero(run: LoopRun, ended: StateMessage, until_s: float) -> None:
    """The stop ends with an explicit zero, then ``stop()``; only exact zeros before ``until_s``."""
    tap = run.tap
    assert tap.all_finite()
    events = [e for e in tap.events if ended.t - EPS <= e.t_s <= ended.t + EPS]
    kinds = [e.kind for e in events]
    assert "stop" in kinds, f"no robot stop() at the end of the stop ({ended.t})"
    last_send = [e for e in events[: kinds.index("stop")] if e.kind == "send"][-1]
    assert last_send.command_rad_s is not None and not np.any(last_send.command_rad_s), "zero before stop()"
    after = tap.commands(ended.t, until_s - EPS)
    assert len(after) > 0 and not np.any(after), "only exact zeros while latched"
    assert [t for t in tap.stop_times() if ended.t - EPS <= t < until_s - EPS] == [pytest.approx(ended.t)]


def assert_latched_until_rearm(run: LoopRun, from_s: float, arm_s: float) -> None:
    """No automatic resume: every tick from ``from_s`` up to the re-arm is stopped and commands zero."""
    window = run.between(from_s, arm_s)
    assert window and all(s.status in ("disarmed", "fault") for s in window)
    assert all(not any(s.joint_velocity_command) for s in window)


def arm_replies(run: LoopRun) -> list[tuple[float, bool, str | None]]:
    """``(time, accepted, reason)`` of every command the test submitted (arm, and disarm if any)."""
    replies = []
    for t_s, request in run.requests:
        reply = request.reply
        assert reply is not None, f"the arm request at {t_s} was never answered"
        replies.append((t_s, reply.accepted, reply.reason))
    return replies


def assert_reanchored(run: LoopRun, rearm_s: float) -> None:
    """At the re-arm the desired point starts at the effector (no jump), though the link left it elsewhere.

    While stopping the display holds the link's point; once stopped (disarmed) it shows the effector,
    where the next arm anchors the link.
    """
    held = [s for s in run.states if s.t < rearm_s + TICK_S / 2 and s.status == "stopping"][-1]
    for latched in (s for s in run.states if held.t < s.t < rearm_s and s.status == "disarmed"):
        assert latched.desired_position_in_world == latched.effector_position_in_world
    first = run.first(lambda s: s.status == "armed", from_s=rearm_s)
    desired, effector = np.array(first.desired_position_in_world), np.array(first.effector_position_in_world)
    assert np.linalg.norm(desired - effector) < 0.005, "the desired point jumped at the re-arm"
    held_offset = np.linalg.norm(np.array(held.desired_position_in_world) - effector)
    assert held_offset > 0.01, "test set-up: the link must have been left away from the effector"
    assert speed(first) < 0.01


# -- rigs as fixtures -------------------------------------------------------------------------------


@pytest.fixture
def motive() -> Iterator[FakeMotiveServer]:
    with FakeMotiveServer() as server:
        yield server


def motive_run(server: FakeMotiveServer, **overrides: Any) -> tuple[LoopRun, MotiveRig]:
    run = LoopRun.start(MotiveRig.config(server, **overrides))
    return run, MotiveRig(server, run)


@pytest.fixture
def endpoint() -> str:
    from kit.zenoh_loopback import loopback_endpoint

    return loopback_endpoint()


# == 1. body marker occluded / missing ================================================================


@pytest.mark.parametrize("lost_as", ["occluded", "missing"])
def test_fm01_natnet_body_lost_stops_latches_and_reanchors(motive: FakeMotiveServer, lost_as: str) -> None:
    run, rig = motive_run(motive)
    with run:
        run.arm_at(0.2)
        flag = "tracking_valid" if lost_as == "occluded" else "in_frame"
        run.at(1.0, setter(rig, flag, False))
        run.at(1.3, setter(rig, flag, True))
        run.arm_at(1.2)  # while lost: refused
        run.arm_at(1.33)  # valid frames again, but fewer than reacquire_frames: refused
        run.arm_at(1.45)  # re-acquired: accepted
        run.run(1.6)

        assert_moving(run, 0.99)
        began, ended = stop_window(run, 1.0)
        # Within the stale limit of the last valid frame (plus the tick that sees it).
        assert began.t <= 1.0 + run.daemon.config.inputs.body_age_limits.decelerate_s + TICK_S + EPS
        assert began.stop_reason in (f"body_{lost_as}", "body_stale")
        assert f"body_{lost_as}" in began.reasons, "the status names the source and why"
        assert began.sources.body.health == lost_as
        last_frame = max(n for t, n in rig.frames_sent if t < 1.0 + EPS)
        for state in run.between(1.0 + TICK_S, 1.3):
            assert state.sources.body.frame_number == last_frame, "nothing from the lost frames is used"
        assert ended.status == "disarmed" and ended.stop_reason == began.stop_reason
        assert_stop_then_zero(run, ended, 1.45)
        assert_latched_until_rearm(run, ended.t, 1.45)
        assert arm_replies(run) == [
            (0.2, True, None),
            (1.2, False, f"body_{lost_as}"),
            (1.33, False, "body_acquiring"),
            (1.45, True, None),
        ]
        assert_reanchored(run, 1.45)
        assert run.between(1.3, 1.45)[-1].sources.body.state == "fresh"


def test_fm01_source_without_new_samples_ramps_then_zero_then_latches() -> None:
    with LoopRun.start(loopback_config("body"), body=ScriptedBody) as run:
        body = run.body
        limits = run.daemon.config.inputs.body_age_limits
        reacquire = run.daemon.config.safety.reacquire_frames
        run.arm_at(0.3)
        run.at(1.2, setter(body, "frozen", True))
        run.arm_at(1.6)  # still frozen: refused
        run.at(2.0, setter(body, "frozen", False))
        run.arm_at(2.0 + (reacquire - 3) * TICK_S)  # too few new samples: refused
        run.arm_at(2.2)
        run.run(2.5)

        assert_moving(run, 1.2, 0.1)
        began, ended = stop_window(run, 1.2)
        assert began.status == "stopping" and began.stop_reason == "body_stale"
        assert_at_tick(began.t, 1.2 + limits.decelerate_s)
        assert began.sources.body.state == "decelerate"
        # The ramp: a straight line from the last armed command to exactly zero by the zero deadline,
        # each step at most its own decrement (never the stop deceleration's if that is too slow).
        ramp = run.tap.commands(began.t - TICK_S - EPS, ended.t + EPS)
        assert largest_step_rad_s(ramp) <= ramp_step_bound_rad_s(run, ramp[0], began.t, 1.2 + limits.zero_s)
        assert np.all(np.diff(np.max(np.abs(ramp), axis=1)) < 0), "the ramp only goes down"
        assert ended.t <= 1.2 + limits.zero_s + TICK_S + EPS, "exactly zero by zero_s"
        assert ended.status == "disarmed" and ended.stop_reason == "body_stale"
        assert_stop_then_zero(run, ended, 2.2)
        assert_latched_until_rearm(run, ended.t, 2.2)
        assert [accepted for _, accepted, _ in arm_replies(run)] == [True, False, False, True]
        assert [reason for _, _, reason in arm_replies(run)][1:3] == ["body_stale", "body_acquiring"]
        assert_reanchored(run, 2.2)


def test_fm01_brief_natnet_occlusion_under_the_stale_limit_does_not_stop(motive: FakeMotiveServer) -> None:
    run, rig = motive_run(motive)
    with run:
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "tracking_valid", False))
        run.at(1.0 + 3 * TICK_S, setter(rig, "tracking_valid", True))  # 3 frames, 15 ms < 50 ms
        run.run(1.3)
        assert run.statuses(0.25, 1.3 - TICK_S) == ["armed"]


def test_fm01_natnet_occlusion_stop_ramps_within_the_stop_deceleration(motive: FakeMotiveServer) -> None:
    run, rig = motive_run(motive)
    with run:
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "tracking_valid", False))
        run.run(1.4)
        began, ended = stop_window(run, 1.0)
        assert began.status == "stopping"
        decel = run.daemon.config.safety.stop_deceleration_rad_s2
        # Until the cut at zero_s, each tick changes the command by at most the stop deceleration.
        cut_s = 1.0 + run.daemon.config.inputs.body_age_limits.zero_s
        assert largest_step_rad_s(run.tap.commands(began.t - TICK_S, min(ended.t, cut_s) - TICK_S)) <= (
            decel * TICK_S + EPS
        )
        assert ended.t > began.t


# == 2. body pose stale ===============================================================================


def test_fm02_motive_paused_stops_showing_age_and_last_frame(motive: FakeMotiveServer) -> None:
    run, rig = motive_run(motive)
    with run:
        limits = run.daemon.config.inputs.body_age_limits
        frame_timeout_s = rig.source.config.frame_timeout_s
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "streaming", False))
        run.at(1.6, setter(rig, "streaming", True))
        run.arm_at(1.75)
        run.run(1.9)

        last_s, last_frame = max((t, n) for t, n in rig.frames_sent if t <= 1.0)
        assert_moving(run, 0.99)
        began, ended = stop_window(run, 1.0)
        assert began.status == "stopping" and began.stop_reason == "body_stale"
        assert "body_stale" in began.reasons
        assert_at_tick(began.t, last_s + limits.decelerate_s)
        decel = run.daemon.config.safety.stop_deceleration_rad_s2
        assert (
            largest_step_rad_s(run.tap.commands(began.t - TICK_S, ended.t - TICK_S)) <= decel * TICK_S + EPS
        )
        assert ended.t <= last_s + limits.zero_s + TICK_S + EPS
        # The status carries the age (from receipt, on the daemon clock) and the last frame number.
        for state in run.between(last_s + TICK_S, 1.6):
            assert state.sources.body.frame_number == last_frame
            assert state.sources.body.age_s == pytest.approx(state.t - last_s, abs=1e-9)
        late = run.first(lambda s: True, from_s=last_s + frame_timeout_s + 2 * TICK_S)
        assert late.sources.body.health == "no_frames" and "body_no_frames" in late.reasons
        assert late.stop_reason == "body_stale"
        assert_stop_then_zero(run, ended, 1.75)
        assert_latched_until_rearm(run, ended.t, 1.75)
        assert arm_replies(run)[-1] == (1.75, True, None)
        assert_reanchored(run, 1.75)


# == 3. NaN / inf =====================================================================================


NON_FINITE_BODY: dict[str, Callable[[PoseSample], PoseSample]] = {
    "nan_position": lambda s: replace(s, position_in_world=np.array([math.nan, 0.0, 1.0])),
    "signalling_nan_position": lambda s: replace(s, position_in_world=np.array([0.5, SIGNALLING_NAN, 1.0])),
    "inf_position": lambda s: replace(s, position_in_world=np.array([0.5, 0.0, math.inf])),
    "inf_quaternion": lambda s: replace(s, quat_xyzw=np.array([0.0, 0.0, -math.inf, 1.0])),
    "nan_quaternion": lambda s: replace(s, quat_xyzw=np.array([math.nan, 0.0, 0.0, 1.0])),
    "nan_receive_time": lambda s: replace(s, receive_time_s=math.nan),
}


def test_fm03_non_finite_body_samples_are_dropped_counted_and_never_reach_the_robot() -> None:
    with LoopRun.start(loopback_config("body"), body=ScriptedBody) as run:
        body = run.body
        run.arm_at(0.3)
        times = [1.1 + 0.05 * i for i in range(len(NON_FINITE_BODY))]
        for t_s, edit in zip(times, NON_FINITE_BODY.values(), strict=True):
            run.at(t_s, setter(body, "edit", edit_once(edit)))
        run.run(1.6)

        assert_moving(run, 1.05, 0.1)
        assert run.statuses(0.31, 1.6 - TICK_S) == ["armed"], (
            "one bad sample among good ones is dropped, no stop"
        )
        for t_s in times:
            bad_tick = run.first(lambda s: True, from_s=t_s + TICK_S / 2)  # the tick that read it
            before = run.first(lambda s: True, from_s=t_s - TICK_S / 2)
            assert bad_tick.sources.body.dropped == before.sources.body.dropped + 1
            assert bad_tick.body_pose_in_world == before.body_pose_in_world, "the last good sample is held"
        assert run.states[-1].sources.body.dropped == len(NON_FINITE_BODY)
        dropped = run.pipeline.inputs.body_guard.update(None, run.states[-1].t).dropped
        assert dropped["non_finite"] == len(NON_FINITE_BODY)
        assert run.tap.all_finite()
        accel = run.daemon.config.safety.joint_acceleration_limit_rad_s2
        assert largest_step_rad_s(run.tap.commands(0.3, 1.6 - TICK_S)) <= accel * TICK_S + EPS
        for state in run.states:
            decode_state(encode_state(state))  # every published state is a valid, finite message


def test_fm03_a_lasting_nan_stream_is_a_stale_body_and_a_controlled_stop() -> None:
    with LoopRun.start(loopback_config("body"), body=ScriptedBody) as run:
        body = run.body
        run.arm_at(0.3)
        run.at(1.2, setter(body, "edit", lambda s, now: NON_FINITE_BODY["nan_position"](s)))
        run.run(1.6)

        began, ended = stop_window(run, 1.2)
        assert began.status == "stopping" and began.stop_reason == "body_stale"
        assert_at_tick(began.t, 1.2 + run.daemon.config.inputs.body_age_limits.decelerate_s)
        dropped = [s.sources.body.dropped for s in run.between(1.2 + TICK_S, 1.6)]
        assert dropped == list(range(dropped[0], dropped[0] + len(dropped))), "one more drop every tick"
        assert_stop_then_zero(run, ended, 1.6)


def test_fm03_natnet_nan_frame_is_dropped_and_counted(motive: FakeMotiveServer) -> None:
    run, rig = motive_run(motive)
    with run:
        run.arm_at(0.2)
        nan_frames = 5

        def nan_frame_then_a_good_one() -> None:
            # A Motive frame with a NaN position (float32 on the wire), then the next good frame,
            # both before the next tick: the bad one is dropped, the good one is used.
            motive.update_body(1, position_m=(math.nan, 1.2, math.nan), tracking_valid=True, in_frame=True)
            frame = motive.next_frame()
            rig.before_frame.append(
                encode_packet(MessageId.FRAMEOFDATA, encode_frame_of_data(frame, motive.natnet_version))
            )

        for i in range(nan_frames):
            run.at(1.0 + 0.05 * i, nan_frame_then_a_good_one)
        run.run(1.4)

        counters = rig.source.counters()
        assert counters["dropped_invalid_pose"] == nan_frames
        assert counters["samples_received"] == len(rig.frames_sent)
        assert run.statuses(0.21, 1.4 - TICK_S) == ["armed"]
        assert_moving(run, 1.35)
        assert run.tap.all_finite()
        assert all(
            s.body_pose_in_world is not None and all(map(math.isfinite, s.body_pose_in_world.position))
            for s in run.between(0.21, 1.4)
        )


def test_fm03_non_finite_joystick_deflection_is_dropped_and_counted() -> None:
    config = loopback_config("joystick", task={"enabled": False})
    with LoopRun.start(config, joystick=ScriptedJoystick) as run:
        joystick = run.joystick
        run.arm_at(0.1)
        run.at(0.2, setter(joystick, "override", (0.6, 0.0, 0.2)))
        bad = [
            np.array([math.nan, 0.0, 0.0]),
            np.array([0.6, SIGNALLING_NAN, 0.2]),
            np.array([0.6, 0.0, math.inf]),
            np.array([-math.inf, 0.0, 0.2]),
        ]
        times = [0.8 + 0.05 * i for i in range(len(bad))]

        def corrupt_once(deflection: np.ndarray) -> Callable[[JoystickSample, float], JoystickSample]:
            done: list[bool] = []

            def edit(sample: JoystickSample, now_s: float) -> JoystickSample:
                if done:
                    return sample
                done.append(True)
                return replace(sample, deflection=deflection)

            return edit

        for t_s, deflection in zip(times, bad, strict=True):
            run.at(t_s, setter(joystick, "edit", corrupt_once(deflection)))
        run.run(1.2)

        assert_moving(run, 0.75, 0.02)
        assert run.statuses(0.11, 1.2 - TICK_S) == ["armed"]
        for t_s in times:
            bad_tick = run.first(lambda s: True, from_s=t_s + TICK_S / 2)
            before = run.first(lambda s: True, from_s=t_s - TICK_S / 2)
            assert bad_tick.sources.joystick.dropped == before.sources.joystick.dropped + 1
            assert bad_tick.joystick_velocity_in_world == before.joystick_velocity_in_world
            assert all(map(math.isfinite, bad_tick.joystick_velocity_in_world))
        assert run.states[-1].sources.joystick.dropped == len(bad)
        assert run.tap.all_finite()


def _poison_model_once(run: LoopRun, at_s: float, what: str) -> None:
    """From ``at_s``, the model's next effector_pose_and_jacobian returns a NaN Jacobian or pose, once."""
    model = run.daemon.model
    original = model.effector_pose_and_jacobian
    armed: list[bool] = []

    def poisoned(joint_positions_rad: np.ndarray) -> tuple[RigidPose, np.ndarray]:
        pose, jacobian = original(joint_positions_rad)
        if armed and armed[0]:
            armed[0] = False
            if what == "jacobian":
                jacobian = np.full_like(jacobian, math.nan)
            else:
                pose = RigidPose(np.array([math.nan, 0.0, math.inf]), pose.rotation)
        return pose, jacobian

    model.effector_pose_and_jacobian = poisoned  # type: ignore[method-assign]
    run.at(at_s, lambda: armed.append(True))


@pytest.mark.parametrize("what", ["jacobian", "effector_pose"])
def test_fm03_non_finite_internal_result_is_a_fault_and_a_stop(what: str) -> None:
    with LoopRun.start(loopback_config("body")) as run:
        _poison_model_once(run, 1.2, what)
        run.arm_at(0.3)
        run.arm_at(1.4)  # refused: a fault is cleared by disarm, not by arm
        run.command_at(1.5, "disarm")  # the operator acknowledges the fault
        run.arm_at(1.6)
        run.run(1.8)

        assert_moving(run, 1.2, 0.1)
        began, ended = stop_window(run, 1.2)
        assert_at_tick(began.t, 1.2 + TICK_S, late_ticks=0)
        assert ended.status == "fault" and ended.stop_reason == "command_non_finite"
        assert "fault:command_non_finite" in ended.reasons
        assert_stop_then_zero(run, ended, 1.5)
        assert_latched_until_rearm(run, ended.t, 1.6)
        replies = arm_replies(run)
        assert replies[0] == (0.3, True, None)
        assert replies[1][1] is False and str(replies[1][2]).startswith("fault_active:command_non_finite")
        assert replies[2] == (1.5, True, None)  # disarm: the robot is healthy, the fault is cleared
        assert replies[3] == (1.6, True, None)
        assert run.tap.all_finite()


def test_fm03_non_finite_internal_result_stop_ramps() -> None:
    with LoopRun.start(loopback_config("body")) as run:
        _poison_model_once(run, 1.2, "jacobian")
        run.arm_at(0.3)
        run.run(1.5)
        began, ended = stop_window(run, 1.2)
        decel = run.daemon.config.safety.stop_deceleration_rad_s2
        assert began.status == "stopping"
        assert largest_step_rad_s(run.tap.commands(began.t - TICK_S, ended.t)) <= decel * TICK_S + EPS


def test_fm03_non_finite_effector_pose_never_reaches_the_state_message() -> None:
    with LoopRun.start(loopback_config("body")) as run:
        _poison_model_once(run, 1.2, "effector_pose")
        run.arm_at(0.3)
        run.run(1.4)
        for state in run.states:
            decode_state(encode_state(state))


# == 4. quaternion zero / not unit / sign flipped =====================================================


def test_fm04_bad_quaternions_are_rejected_and_near_unit_ones_normalised() -> None:
    with LoopRun.start(loopback_config("body"), body=ScriptedBody) as run:
        body = run.body
        tolerance = run.daemon.config.safety.quat_norm_tolerance
        rejected = {
            "zero": lambda s: replace(s, quat_xyzw=np.zeros(4)),
            "long": lambda s: replace(s, quat_xyzw=s.quat_xyzw * (1.0 + 5 * tolerance)),
            "short": lambda s: replace(s, quat_xyzw=s.quat_xyzw * (1.0 - 5 * tolerance)),
            "just_beyond": lambda s: replace(s, quat_xyzw=s.quat_xyzw * (1.0 + 1.2 * tolerance)),
        }
        accepted = {
            "just_within": lambda s: replace(s, quat_xyzw=s.quat_xyzw * (1.0 + 0.8 * tolerance)),
            "slightly_short": lambda s: replace(s, quat_xyzw=s.quat_xyzw * (1.0 - 0.5 * tolerance)),
        }
        plan = list(rejected.values()) + list(accepted.values())
        times = [1.1 + 0.05 * i for i in range(len(plan))]
        for t_s, edit in zip(times, plan, strict=True):
            run.at(t_s, setter(body, "edit", edit_once(edit)))
        run.arm_at(0.3)
        run.run(1.5)

        assert run.statuses(0.31, 1.5 - TICK_S) == ["armed"]
        for index, t_s in enumerate(times):
            tick = run.first(lambda s: True, from_s=t_s + TICK_S / 2)
            before = run.first(lambda s: True, from_s=t_s - TICK_S / 2)
            grew = tick.sources.body.dropped - before.sources.body.dropped
            assert grew == (1 if index < len(rejected) else 0), list(rejected) + list(accepted)
            assert tick.body_pose_in_world is not None
            norm = math.sqrt(sum(v * v for v in tick.body_pose_in_world.quat_xyzw))
            assert norm == pytest.approx(1.0, abs=1e-12), "a used quaternion is exactly unit"
            if index >= len(rejected):
                assert tick.body_pose_in_world != before.body_pose_in_world, "within tolerance: used"
        dropped = run.pipeline.inputs.body_guard.update(None, run.states[-1].t).dropped
        assert dropped["quat_norm"] == len(rejected)
        assert run.tap.all_finite()


def test_fm04_sign_flip_every_other_frame_makes_no_spike() -> None:
    def run_with(flip: bool) -> LoopRun:
        run = LoopRun.start(loopback_config("body"), body=ScriptedBody)
        body = run.body
        count = [0]

        def flip_every_other(sample: PoseSample, now_s: float) -> PoseSample:
            count[0] += 1
            return replace(sample, quat_xyzw=-sample.quat_xyzw) if count[0] % 2 else sample

        if flip:
            run.at(0.5, setter(body, "edit", flip_every_other))
        run.arm_at(0.3)
        run.run(1.6)
        run.close()
        return run

    plain, flipped = run_with(False), run_with(True)
    assert flipped.statuses(0.31, 1.6 - TICK_S) == ["armed"]
    assert flipped.states[-1].sources.body.dropped == 0, "q and -q are the same rotation: accepted"
    # The same commands as without the flips: no spike, not even a small one.
    np.testing.assert_allclose(flipped.tap.commands(), plain.tap.commands(), rtol=0, atol=1e-12)
    assert_moving(flipped, 1.0, 0.1)
    quats = np.array(
        [s.body_pose_in_world.quat_xyzw for s in flipped.between(0.5, 1.6) if s.body_pose_in_world]
    )
    assert np.all(np.sum(quats[1:] * quats[:-1], axis=1) > 0.99), "the orientation never changes sign"


# == 5. tracking jump / marker swap ===================================================================


def test_fm05_single_frame_jump_is_rejected_and_the_last_good_sample_held() -> None:
    with LoopRun.start(loopback_config("body"), body=ScriptedBody) as run:
        body = run.body
        safety = run.daemon.config.safety
        half = math.radians(1.5 * safety.jump_angle_deg) / 2.0
        turn = np.array([0.0, 0.0, math.sin(half), math.cos(half)])
        jump_m = safety.jump_position_m
        jumps: list[Callable[[PoseSample], PoseSample]] = [
            lambda s: replace(s, position_in_world=s.position_in_world + np.array([3 * jump_m, 0.0, 0.0])),
            lambda s: replace(s, position_in_world=s.position_in_world + np.array([0.0, 0.0, -1.5 * jump_m])),
            # A marker swap that turns the body by 1.5 x the angle threshold.
            lambda s: replace(s, quat_xyzw=_quat_multiply(turn, s.quat_xyzw)),
        ]
        times = [1.1 + 0.05 * i for i in range(len(jumps))]
        for t_s, edit in zip(times, jumps, strict=True):
            run.at(t_s, setter(body, "edit", edit_once(edit)))
        run.arm_at(0.3)
        run.run(1.5)

        assert run.statuses(0.31, 1.5 - TICK_S) == ["armed"]
        for t_s in times:
            tick = run.first(lambda s: True, from_s=t_s + TICK_S / 2)
            before = run.first(lambda s: True, from_s=t_s - TICK_S / 2)
            assert tick.sources.body.dropped == before.sources.body.dropped + 1
            assert tick.body_pose_in_world == before.body_pose_in_world, "the last good sample is held"
            assert tick.sources.body.age_s == pytest.approx(TICK_S, abs=1e-9)
        dropped = run.pipeline.inputs.body_guard.update(None, run.states[-1].t).dropped
        assert dropped["jump"] == len(jumps)
        accel = safety.joint_acceleration_limit_rad_s2
        assert largest_step_rad_s(run.tap.commands(0.3, 1.5 - TICK_S)) <= accel * TICK_S + EPS
        assert_moving(run, 1.45, 0.05)


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def test_fm05_lasting_marker_swap_goes_stale_stops_and_reacquires_where_it_is(
    motive: FakeMotiveServer,
) -> None:
    run, rig = motive_run(motive)
    with run:
        limits = run.daemon.config.inputs.body_age_limits
        run.arm_at(0.2)
        swapped_at: list[float] = []

        def swap() -> None:  # from the next frame on, Motive streams the thorax 0.3 m away, and stays so
            swapped_at.append(run.daemon.clock.now())
            rig.path.offset_in_world = np.array([0.0, 0.3, 0.0])

        run.at(1.0 - TICK_S, swap)
        run.arm_at(1.4)
        run.run(1.6)

        last_good_s = swapped_at[0]  # the last frame before the swap went out after this tick
        assert_moving(run, 0.98)
        began, ended = stop_window(run, 1.0)
        assert began.status == "stopping" and began.stop_reason == "body_stale"
        assert_at_tick(began.t, last_good_s + limits.decelerate_s)
        held = run.first(lambda s: True, from_s=last_good_s + TICK_S / 2)  # the tick that used it
        for state in run.between(held.t, began.t - TICK_S):
            assert state.status == "armed"
            assert state.body_pose_in_world == held.body_pose_in_world, "the last good sample is held"
        jumps = [s.sources.body.dropped for s in run.between(1.0, began.t)]
        assert jumps == sorted(jumps) and jumps[-1] - jumps[0] == len(jumps) - 1, (
            "each swapped frame rejected"
        )
        decel = run.daemon.config.safety.stop_deceleration_rad_s2
        assert (
            largest_step_rad_s(run.tap.commands(began.t - TICK_S, ended.t - TICK_S)) <= decel * TICK_S + EPS
        )
        assert_stop_then_zero(run, ended, 1.4)
        assert_latched_until_rearm(run, ended.t, 1.4)
        # After the stop the swapped body is re-acquired where it is; the re-arm re-anchors there.
        assert arm_replies(run)[-1] == (1.4, True, None)
        rearmed = run.first(lambda s: s.status == "armed", from_s=1.4)
        assert rearmed.body_pose_in_world is not None
        # The pose it uses is the swapped one, as sent the tick before (float32 on the wire).
        np.testing.assert_allclose(
            rearmed.body_pose_in_world.position, rig.path.position_at(rearmed.t - TICK_S), atol=1e-5
        )
        assert_reanchored(run, 1.4)


# == 6. SpaceMouse unplugged / stuck ==================================================================


class SpaceMouseRig:
    """The real SpaceMouse adapter on a stand-in HID bus as the loop's joystick, read once per tick
    (``poll_once``).

    :meth:`start` builds the loop with this adapter in its joystick slot (by injection: the daemon
    builds, opens and closes it, as it does a configured SpaceMouse).
    """

    def __init__(self) -> None:
        pytest.importorskip("pyspacemouse", reason="the spacemouse extra is not installed")
        from kit.spacemouse_fakes import StandInHidBus, StandInHidDevice

        from adapters.spacemouse.config import SpaceMouseConfig

        self.device = StandInHidDevice()
        self.bus = StandInHidBus(self.device)
        self.config = SpaceMouseConfig()
        self._source: Any = None
        self.push: tuple[int, int, int] | None = None  # raw HID translation, repeated every tick

    def _create(self, slot: str, slot_config: Any, context: AdapterContext) -> Any:
        if slot != "joystick":
            return registry.create(slot, slot_config, context)
        from adapters.spacemouse.device import SpaceMouseSource

        self._source = SpaceMouseSource(
            self.config, context, enumerate_hid=self.bus.enumerate, start_reader=False
        )
        return self._source

    def start(self, config: Config) -> LoopRun:
        """The loop on the simulated clock, its joystick this adapter."""
        run = LoopRun.start(config, create_adapter=self._create)
        assert run.joystick is self._source, "the pipeline reads the injected adapter"
        run.every_tick.append(self.feed)
        return run

    @property
    def source(self) -> Any:
        """The adapter the daemon built (after :meth:`start`)."""
        assert self._source is not None, "start() builds it"
        return self._source

    def feed(self, now_s: float) -> None:
        from kit.spacemouse_fakes import translation_report

        if self.push is not None and self.device.is_open():
            self.device.send(translation_report(*self.push))
        self.source.poll_once()

    def unplug(self) -> None:
        self.bus.unplug(self.device)

    def replug(self) -> None:
        from kit.spacemouse_fakes import StandInHidDevice

        self.device = StandInHidDevice(path="hidraw-standin-replugged")
        self.bus.plug(self.device)


def test_fm06_spacemouse_unplugged_mid_motion_stops_and_resumes_only_from_rest() -> None:
    mouse = SpaceMouseRig()
    with mouse.start(loopback_config("joystick", task={"enabled": False})) as run:
        run.arm_at(0.1)
        run.at(0.15, setter(mouse, "push", (0, 0, 0)))  # touched: seen at rest once
        run.at(0.2, setter(mouse, "push", (200, 0, 0)))
        run.at(1.0, mouse.unplug)
        run.arm_at(1.3)  # unplugged: refused
        run.at(1.5, mouse.replug)  # the hand still pushes when it comes back
        run.arm_at(2.7)  # reconnected, deflected: refused
        run.at(2.75, setter(mouse, "push", (0, 0, 0)))
        run.arm_at(2.85)
        run.at(2.9, setter(mouse, "push", (200, 0, 0)))
        run.run(3.2)

        assert_moving(run, 0.99, 0.05)
        began, ended = stop_window(run, 1.0)
        assert began.status == "stopping" and began.stop_reason == "joystick_unplugged"
        assert_at_tick(began.t, 1.0 + TICK_S)  # the reader notices at its next poll, the loop a tick later
        assert began.sources.joystick.health == "unplugged" and "joystick_unplugged" in began.reasons
        decel = run.daemon.config.safety.stop_deceleration_rad_s2
        ramp = run.tap.commands(began.t - TICK_S, ended.t)
        assert largest_step_rad_s(ramp) <= decel * TICK_S + EPS, "a controlled stop: the ramp"
        assert ended.status == "disarmed" and ended.stop_reason == "joystick_unplugged"
        assert_stop_then_zero(run, ended, 2.85)
        assert_latched_until_rearm(run, ended.t, 2.85)
        assert mouse.source.unplugs == 1 and mouse.source.reconnect_attempts >= 1
        back = run.first(lambda s: s.sources.joystick.health is None, from_s=1.5)
        assert back.t < 2.7, "reconnected"
        assert "joystick_needs_rest" in run.first(lambda s: True, from_s=2.7).reasons
        assert arm_replies(run) == [
            (0.1, True, None),
            (1.3, False, "joystick_unplugged"),
            (2.7, False, "joystick_not_at_rest"),
            (2.85, True, None),
        ]
        assert all(speed(s) == 0.0 for s in run.between(2.85, 2.9))
        assert_moving(run, 3.15, 0.02)  # pushed again after the re-arm: it moves


def test_fm06_stuck_spacemouse_value_stops_and_resumes_only_from_rest() -> None:
    mouse = SpaceMouseRig()
    with mouse.start(loopback_config("joystick", task={"enabled": False})) as run:
        limits = run.daemon.config.inputs.joystick_age_limits
        run.arm_at(0.1)
        run.at(0.15, setter(mouse, "push", (0, 0, 0)))
        run.at(0.2, setter(mouse, "push", (200, 0, 0)))
        stuck_from = [0.0]

        def freeze_reports() -> None:  # the last report was non-zero and nothing comes any more
            stuck_from[0] = run.daemon.clock.now()
            mouse.push = None

        run.at(1.0, freeze_reports)
        run.at(1.5, setter(mouse, "push", (200, 0, 0)))  # reports again, still deflected
        run.arm_at(1.6)
        run.at(1.7, setter(mouse, "push", (0, 0, 0)))
        run.arm_at(1.8)
        run.at(1.85, setter(mouse, "push", (0, 200, 0)))
        run.run(2.2)

        began, ended = stop_window(run, 1.0)
        assert began.status == "stopping" and began.stop_reason == "joystick_stale"
        assert_at_tick(began.t, stuck_from[0] + limits.decelerate_s)
        ramp = run.tap.commands(began.t - TICK_S - EPS, ended.t + EPS)
        deadline_s = stuck_from[0] + limits.zero_s
        assert largest_step_rad_s(ramp) <= ramp_step_bound_rad_s(run, ramp[0], began.t, deadline_s)
        stuck = run.first(lambda s: s.sources.joystick.health is not None, from_s=1.0)
        assert stuck.sources.joystick.health == "stuck"
        assert_stop_then_zero(run, ended, 1.8)
        assert_latched_until_rearm(run, ended.t, 1.8)
        assert [(accepted, reason) for _, accepted, reason in arm_replies(run)] == [
            (True, None),
            (False, "joystick_not_at_rest"),
            (True, None),
        ]
        assert_moving(run, 2.15, 0.02)


def test_fm06_stuck_spacemouse_value_is_exactly_zero_beyond_the_zero_age() -> None:
    mouse = SpaceMouseRig()
    with mouse.start(loopback_config("joystick", task={"enabled": False})) as run:
        limits = run.daemon.config.inputs.joystick_age_limits
        run.arm_at(0.1)
        run.at(0.15, setter(mouse, "push", (0, 0, 0)))
        run.at(0.2, setter(mouse, "push", (350, 0, 0)))  # full deflection
        run.at(1.0, setter(mouse, "push", None))  # the last report was at 1.0 s
        run.run(1.4)
        assert_moving(run, 0.99, 0.1)
        late = run.tap.commands(1.0 + limits.zero_s + TICK_S, 1.4 - TICK_S)
        assert not np.any(late), "a joystick value older than zero_s commands exactly zero"


# == 7. HoloLens stream lost / re-localised ===========================================================


@zenoh_required
def test_fm07_hololens_stream_lost_stops_and_latches(endpoint: str) -> None:
    from apps.fake_headset import FakeHeadset

    with (
        LoopRun.start(HeadsetRig.config(endpoint)) as run,
        FakeHeadset(connect=[endpoint], key_prefix=HeadsetRig.PREFIX, frame="right_handed_z_up") as app,
    ):
        rig = HeadsetRig(app, run)
        limits = run.daemon.config.inputs.body_age_limits
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "streaming", False))
        run.at(1.3, setter(rig, "streaming", True))
        run.arm_at(1.31)  # one fresh pose: refused
        run.arm_at(1.45)
        run.run(1.6)

        assert_moving(run, 0.99)
        began, ended = stop_window(run, 1.0)
        assert began.status == "stopping" and began.stop_reason == "body_stale"
        assert_at_tick(began.t, 1.0 + limits.decelerate_s)
        decel = run.daemon.config.safety.stop_deceleration_rad_s2
        assert (
            largest_step_rad_s(run.tap.commands(began.t - TICK_S, ended.t - TICK_S)) <= decel * TICK_S + EPS
        )
        assert_stop_then_zero(run, ended, 1.45)
        assert_latched_until_rearm(run, ended.t, 1.45)
        assert [(accepted, reason) for _, accepted, reason in arm_replies(run)] == [
            (True, None),
            (False, "body_acquiring"),
            (True, None),
        ]
        assert_reanchored(run, 1.45)


@zenoh_required
@pytest.mark.parametrize("source", ["held", "body"])
def test_fm07_a_lost_headset_stops_joystick_mode_when_the_head_turns_the_effector(
    endpoint: str, source: str
) -> None:
    """With ``control.orientation.source: body`` the head is an input of joystick mode too: its stream
    lost is the controlled stop it is in body mode (``body_stale``); with the orientation held, joystick
    mode goes on without it."""
    from apps.fake_headset import FakeHeadset

    config = HeadsetRig.config(endpoint, control={"mode": "joystick", "orientation": {"source": source}})
    with (
        LoopRun.start(config) as run,
        FakeHeadset(connect=[endpoint], key_prefix=HeadsetRig.PREFIX, frame="right_handed_z_up") as app,
    ):
        rig = HeadsetRig(app, run)
        limits = run.daemon.config.inputs.body_age_limits
        run.arm_at(0.2)
        run.at(0.6, setter(rig, "streaming", False))
        run.run(1.0)

    assert [(accepted, reason) for _, accepted, reason in arm_replies(run)] == [(True, None)]
    armed = run.first(lambda s: s.status == "armed")
    if source == "held":
        assert all(s.status == "armed" for s in run.between(armed.t, 0.99))  # until the run's own end
        return
    stopped = run.first(lambda s: s.status != "armed", from_s=armed.t)
    # The stick at rest, the arm still: the stop completes in its own tick (disarmed, its reason kept).
    assert stopped.status == "disarmed" and stopped.stop_reason == "body_stale"
    assert_at_tick(stopped.t, 0.6 + limits.decelerate_s)


@zenoh_required
def test_fm07_hololens_relocalization_stops_using_it_and_latches(endpoint: str) -> None:
    from apps.fake_headset import FakeHeadset

    report_s = 0.4
    config = HeadsetRig.config(
        endpoint, inputs={"body": {"kind": "hololens", "relocalized_report_s": report_s}}
    )
    with (
        LoopRun.start(config) as run,
        FakeHeadset(connect=[endpoint], key_prefix=HeadsetRig.PREFIX, frame="right_handed_z_up") as app,
    ):
        rig = HeadsetRig(app, run)

        def relocalize() -> None:  # the headset's world moved: same head, new coordinates
            rig.relocalization_count = 1
            rig.path.offset_in_world = np.array([0.4, -0.2, 0.0])

        run.arm_at(0.2)
        run.at(1.0, relocalize)
        run.arm_at(1.2)  # fresh poses, but the world just moved: refused
        run.arm_at(1.0 + report_s + 0.1)
        run.run(1.7)

        assert_moving(run, 0.99)
        began, ended = stop_window(run, 1.0)
        assert_at_tick(began.t, 1.0 + TICK_S)  # published after the next tick, seen by the one after
        assert began.stop_reason == "body_relocalized" and "body_relocalized" in began.reasons
        # Stop using it: no pose of the moved world is used while the report lasts.
        for state in run.between(1.0 + 2 * TICK_S, 1.0 + report_s - TICK_S):
            assert state.body_pose_in_world is None and state.sources.body.health == "relocalized"
        assert ended.status == "disarmed" and ended.stop_reason == "body_relocalized"
        assert_stop_then_zero(run, ended, 1.0 + report_s + 0.1)
        assert_latched_until_rearm(run, ended.t, 1.0 + report_s + 0.1)
        assert [(accepted, reason) for _, accepted, reason in arm_replies(run)] == [
            (True, None),
            (False, "body_relocalized"),
            (True, None),
        ]
        assert rig.source.relocalizations == 1
        assert_reanchored(run, 1.0 + report_s + 0.1)


@zenoh_required
def test_fm07_hololens_relocalization_stop_ramps(endpoint: str) -> None:
    from apps.fake_headset import FakeHeadset

    with (
        LoopRun.start(HeadsetRig.config(endpoint)) as run,
        FakeHeadset(connect=[endpoint], key_prefix=HeadsetRig.PREFIX, frame="right_handed_z_up") as app,
    ):
        rig = HeadsetRig(app, run)
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "relocalization_count", 1))
        run.run(1.3)
        began, ended = stop_window(run, 1.0)
        decel = run.daemon.config.safety.stop_deceleration_rad_s2
        assert began.status == "stopping"
        assert largest_step_rad_s(run.tap.commands(began.t - TICK_S, ended.t)) <= decel * TICK_S + EPS


# == 8. Zenoh peer lost / restarted / delayed burst ===================================================


@zenoh_required
def test_fm08_bridge_peer_lost_then_restarted_needs_fresh_data_and_a_rearm(endpoint: str) -> None:
    with LoopRun.start(BridgeRig.config(endpoint)) as run:
        rig = BridgeRig(endpoint, run)
        limits = run.daemon.config.inputs.body_age_limits
        run.arm_at(0.2)
        run.at(1.0, rig.lose_peer)
        run.at(1.3, rig.restart_peer)  # the bridge (or the router) comes back, publishing again
        run.arm_at(1.32)
        run.arm_at(1.45)
        run.run(1.6)
        rig.lose_peer()

        assert_moving(run, 0.99)
        began, ended = stop_window(run, 1.0)
        assert began.status == "stopping" and began.stop_reason == "body_stale"
        assert_at_tick(began.t, 1.0 + limits.decelerate_s)
        decel = run.daemon.config.safety.stop_deceleration_rad_s2
        assert (
            largest_step_rad_s(run.tap.commands(began.t - TICK_S, ended.t - TICK_S)) <= decel * TICK_S + EPS
        )
        assert_stop_then_zero(run, ended, 1.45)
        assert_latched_until_rearm(run, ended.t, 1.45)
        assert run.between(1.3, 1.45)[-1].sources.body.state == "fresh", "fresh data alone does not resume"
        assert [(accepted, reason) for _, accepted, reason in arm_replies(run)] == [
            (True, None),
            (False, "body_acquiring"),
            (True, None),
        ]
        assert_reanchored(run, 1.45)


@zenoh_required
def test_fm08_a_delayed_burst_counts_as_its_newest_sample_only(endpoint: str) -> None:
    with LoopRun.start(BridgeRig.config(endpoint)) as run:
        rig = BridgeRig(endpoint, run)
        burst_size = 8

        def hiccup() -> None:
            rig.streaming = False  # 30 ms without a message (under the stale limit) ...

        def burst() -> None:  # ... then everything the network held back, at once
            now_s = run.daemon.clock.now()
            payloads = [
                rig.payload(rig.path.position_at(now_s - (burst_size - 1 - i) * TICK_S))
                for i in range(burst_size)
            ]
            rig.publish(payloads, valid=burst_size)
            rig.streaming = True

        run.arm_at(0.2)
        run.at(1.0, hiccup)
        run.at(1.03, burst)
        run.run(1.2)
        rig.lose_peer()

        assert run.statuses(0.21, 1.2 - TICK_S) == ["armed"]
        after = run.first(lambda s: True, from_s=1.03 + TICK_S / 2)
        before = run.first(lambda s: True, from_s=1.03 - TICK_S / 2)
        # Only the newest of the burst counts: its frame number, its pose; nothing replayed.
        assert before.sources.body.frame_number is not None
        assert after.sources.body.frame_number == before.sources.body.frame_number + burst_size
        assert after.sources.body.age_s == pytest.approx(TICK_S, abs=1e-9)
        assert after.body_pose_in_world is not None
        np.testing.assert_allclose(after.body_pose_in_world.position, rig.path.position_at(1.03), atol=1e-12)
        poses = [s.body_pose_in_world for s in run.between(1.0 + TICK_S, 1.03 + TICK_S)]
        assert len({p.position for p in poses if p is not None}) == 2, "held, then the newest: no backlog"
        accel = run.daemon.config.safety.joint_acceleration_limit_rad_s2
        assert largest_step_rad_s(run.tap.commands(0.2, 1.2 - TICK_S)) <= accel * TICK_S + EPS
        assert run.tap.all_finite()


@zenoh_required
def test_fm08_a_burst_after_a_stop_neither_resumes_nor_reacquires(endpoint: str) -> None:
    with LoopRun.start(BridgeRig.config(endpoint)) as run:
        rig = BridgeRig(endpoint, run)
        reacquire = run.daemon.config.safety.reacquire_frames
        burst_size = 5 * reacquire

        def delayed_burst() -> None:  # a queue of old messages, flushed when the link recovers
            now_s = run.daemon.clock.now()
            positions = [rig.path.position_at(now_s - 0.2 + i * TICK_S) for i in range(burst_size)]
            rig.publish([rig.payload(p) for p in positions], valid=burst_size)

        run.arm_at(0.2)
        run.at(1.0, setter(rig, "streaming", False))
        run.at(1.3, delayed_burst)
        run.arm_at(1.3 + TICK_S)  # right after the burst: refused (one new sample, not a run)
        run.at(1.5, setter(rig, "streaming", True))
        run.arm_at(1.5 + (reacquire + 2) * TICK_S)
        run.run(1.7)
        rig.lose_peer()

        _, ended = stop_window(run, 1.0)
        assert ended.status == "disarmed" and ended.stop_reason == "body_stale"
        after_burst = run.first(lambda s: True, from_s=1.3 + TICK_S / 2)
        assert after_burst.sources.body.state == "acquiring", "a burst is one new sample, not fresh tracking"
        assert_latched_until_rearm(run, ended.t, 1.5 + (reacquire + 2) * TICK_S)
        replies = arm_replies(run)
        assert replies[1][1:] == (False, "body_acquiring")
        assert replies[2][1:] == (True, None)


# == 9. malformed, truncated, oversized ===============================================================


def _natnet_garbage(server: FakeMotiveServer) -> list[bytes]:
    frame = encode_packet(
        MessageId.FRAMEOFDATA, encode_frame_of_data(server.next_frame(), server.natnet_version)
    )
    rng = np.random.default_rng(9)
    return [
        frame[: len(frame) // 2],  # truncated: the header announces more than arrived
        frame[:3],  # shorter than the header
        struct.pack("<HH", 0x7777, 4) + b"\x00" * 4,  # unknown message id
        struct.pack("<HH", int(MessageId.FRAMEOFDATA), 40) + rng.bytes(40),  # a frame of noise
        struct.pack("<HH", int(MessageId.FRAMEOFDATA), 0),  # an empty frame
    ]


def test_fm09_malformed_natnet_packets_are_dropped_and_never_keep_the_body_alive(
    motive: FakeMotiveServer,
) -> None:
    run, rig = motive_run(motive)
    with run:
        batch = _natnet_garbage(motive)
        sent: list[int] = []

        def garbage_each_tick(now_s: float) -> None:
            if now_s >= 0.5:  # every tick, next to the good frame
                rig.garbage.extend(batch)
                sent.append(len(batch))

        run.every_tick.insert(0, garbage_each_tick)
        run.arm_at(0.2)
        run.at(1.0, setter(rig, "streaming", False))  # from now on: garbage only
        run.run(1.3)

        assert sum(sent) > 0 and rig.source.packets_dropped == sum(sent)
        assert rig.source.counters()["samples_received"] == len(rig.frames_sent)
        assert run.statuses(0.21, 1.0) == ["armed"], "garbage between good frames changes nothing"
        assert_moving(run, 0.99)
        began, ended = stop_window(run, 1.0)
        assert began.stop_reason == "body_stale", "garbage is no sign of life"
        last_frame = max(n for _, n in rig.frames_sent)
        assert all(s.sources.body.frame_number == last_frame for s in run.between(1.0 + TICK_S, 1.3))
        assert_stop_then_zero(run, ended, 1.3)
        # The loop kept ticking on its grid: no exception, no missed tick.
        stats = run.daemon.stats
        assert stats.ticks == len(run.states) >= 1.3 * 200 and stats.missed_ticks == 0


def _one_bad_payload_per_tick(run: LoopRun, rig: Any, garbage: list[bytes]) -> list[int]:
    """From 0.5 s, one bad payload per tick between the good poses (a burst of them could be dropped
    by Zenoh itself: the publisher uses congestion control DROP, as a real-time stream should);
    armed at 0.2 s, the good stream ends at 1.0 s. Returns the list that counts what was sent."""
    sent: list[int] = []

    def feed(now_s: float) -> None:
        if now_s >= 0.5:
            rig.garbage.append(garbage[len(sent) % len(garbage)])
            sent.append(1)

    run.every_tick.insert(0, feed)
    run.arm_at(0.2)
    run.at(1.0, setter(rig, "streaming", False))
    return sent


def _assert_garbage_kept_nothing_alive(run: LoopRun) -> None:
    """Armed and moving through the garbage; once the good stream ends, a stale stop all the same;
    the loop kept ticking on its grid (no exception, no missed tick)."""
    assert run.statuses(0.21, 1.0) == ["armed"]
    assert_moving(run, 0.99)
    began, ended = stop_window(run, 1.0)
    assert began.stop_reason == "body_stale", "garbage is no sign of life"
    assert_stop_then_zero(run, ended, 1.3)
    stats = run.daemon.stats
    assert stats.ticks == len(run.states) >= 1.3 * 200 and stats.missed_ticks == 0


def _zenoh_garbage(valid: dict[str, Any]) -> list[bytes]:
    """Bad variants of the valid message ``valid``: each one must be dropped, none may count."""
    text = json.dumps(valid)
    assert "1.0]" in text, "test set-up: the NaN/Infinity variants replace the quaternion's w"
    without_quat = {k: v for k, v in valid.items() if k != "quat_xyzw"}
    return [
        b"",
        b"not json at all",
        text[: len(text) // 2].encode(),  # truncated
        text.encode() + b" " * (MAX_PAYLOAD_BYTES + 1 - len(text)),  # oversized (valid JSON inside)
        b"\xff\xfe" + text.encode(),  # not UTF-8
        text.replace("1.0]", "NaN]").encode(),  # a NaN literal
        text.replace("1.0]", "Infinity]").encode(),
        json.dumps(without_quat).encode(),  # no orientation: never defaulted to identity
        json.dumps({**valid, "schema_version": 99}).encode(),
        json.dumps({**valid, "extra": 1}).encode(),
        json.dumps({**valid, "quat_xyzw": [0.0, 0.0, 0.0, 0.0]}).encode(),
        json.dumps([valid]).encode(),
        b'{"a":' * 5000,  # deeply nested
    ]


@zenoh_required
def test_fm09_malformed_headset_payloads_are_dropped_and_never_keep_the_body_alive(endpoint: str) -> None:
    from apps.fake_headset import FakeHeadset

    with (
        LoopRun.start(HeadsetRig.config(endpoint)) as run,
        FakeHeadset(connect=[endpoint], key_prefix=HeadsetRig.PREFIX, frame="right_handed_z_up") as app,
    ):
        rig = HeadsetRig(app, run)
        valid = json.loads(app.message((0.5, 0.0, 1.5), (0.0, 0.0, 0.0, 1.0)).model_dump_json())
        garbage = _zenoh_garbage(valid)
        sent = _one_bad_payload_per_tick(run, rig, garbage)
        run.run(1.3)

        assert rig.source.dropped == sum(sent) > 0
        # The state shows the adapter's drops (how many by the last tick depends on Zenoh's delivery).
        before_garbage = run.first(lambda s: s.t >= 0.5).sources.body.dropped
        assert before_garbage < run.states[-1].sources.body.dropped <= rig.source.dropped, "drops shown"
        _assert_garbage_kept_nothing_alive(run)


@zenoh_required
def test_fm09_malformed_bridge_payloads_are_dropped_and_never_keep_the_body_alive(endpoint: str) -> None:
    with LoopRun.start(BridgeRig.config(endpoint)) as run:
        rig = BridgeRig(endpoint, run)
        valid = json.loads(rig.payload(np.array([0.5, 0.0, 1.0])))
        garbage = [
            *_zenoh_garbage(valid),
            json.dumps({**valid, "position_in_world": ["0.5", 0.0, 1.0]}).encode(),  # strict: a string
            json.dumps({**valid, "health": "bad health/with slash"}).encode(),
        ]
        dropped_before = rig.source.dropped
        sent = _one_bad_payload_per_tick(run, rig, garbage)
        run.run(1.3)
        rig.lose_peer()

        assert rig.source.dropped - dropped_before == sum(sent) > 0
        # The state shows the adapter's drops (how many by the last tick depends on Zenoh's delivery).
        before_garbage = run.first(lambda s: s.t >= 0.5).sources.body.dropped
        assert before_garbage < run.states[-1].sources.body.dropped <= rig.source.dropped, "drops shown"
        _assert_garbage_kept_nothing_alive(run)
