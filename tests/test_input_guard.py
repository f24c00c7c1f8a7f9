"""The input guards on a fake time line: each rule by hand, then invariants over arbitrary sequences."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from adapters.base import JoystickSample, PoseSample
from daemon.config.safety import AgeLimits, SafetyConfig
from daemon.sense.input_guard import (
    BODY_DROP_REASONS,
    JOYSTICK_DROP_REASONS,
    BodyGuardResult,
    BodySampleGuard,
    JoystickSampleGuard,
    jump_allowance,
)

SIGNALLING_NAN = struct.unpack("<d", struct.pack("<Q", 0x7FF0000000000001))[0]
LIMITS = AgeLimits(decelerate_s=0.05, zero_s=0.1, lost_s=1.0)
JOYSTICK_LIMITS = AgeLimits(decelerate_s=0.1, zero_s=0.15, lost_s=1.0)
IDENTITY = (0.0, 0.0, 0.0, 1.0)
DT = 0.01


def quat_about_z(angle_deg: float) -> tuple[float, float, float, float]:
    half = math.radians(angle_deg) / 2.0
    return (0.0, 0.0, math.sin(half), math.cos(half))


def pose(
    t: float, position: object = (0.0, 0.0, 1.0), quat: object = IDENTITY, frame: object = None
) -> PoseSample:
    return PoseSample(np.asarray(position), np.asarray(quat), t, None, frame)  # type: ignore[arg-type]


def acquired_guard(frames: int = 3) -> tuple[BodySampleGuard, float]:
    """A guard tracking a still body at (0, 0, 1), and the time of its last sample."""
    guard = BodySampleGuard(SafetyConfig(reacquire_frames=frames), LIMITS)
    t = 0.0
    for index in range(frames):
        t = index * DT
        result = guard.update(pose(t, frame=index), t)
    assert result.state == "fresh"
    return guard, t


# -- body: acquisition and freshness -------------------------------------------------------------


def test_nothing_valid_is_missing_and_acquisition_needs_a_consistent_run() -> None:
    guard = BodySampleGuard(SafetyConfig(reacquire_frames=3), LIMITS)
    first = guard.update(None, 0.0)
    assert (first.state, first.sample, first.age_s, first.acquired_frames) == ("missing", None, None, 0)
    assert dict(first.dropped) == dict.fromkeys(BODY_DROP_REASONS, 0)
    assert guard.update(pose(0.01, position=(math.nan, 0, 0)), 0.01).state == "missing"
    states = [guard.update(pose(t), t) for t in (0.02, 0.03)]
    assert [(r.state, r.acquired_frames, r.sample) for r in states] == [
        ("acquiring", 1, None),
        ("acquiring", 2, None),
    ]
    # An inconsistent frame (a marker swap?) restarts the run from itself.
    swapped = guard.update(pose(0.04, position=(0.5, 0.0, 1.0)), 0.04)
    assert (swapped.state, swapped.acquired_frames) == ("acquiring", 1)
    for t in (0.05, 0.06):
        result = guard.update(pose(t, position=(0.5, 0.0, 1.0)), t)
    assert result.state == "fresh" and result.acquired_frames == 0
    assert result.sample is not None
    np.testing.assert_allclose(result.sample.position_in_world, (0.5, 0.0, 1.0))


def test_a_rejected_sample_breaks_the_run() -> None:
    guard = BodySampleGuard(SafetyConfig(reacquire_frames=3), LIMITS)
    guard.update(pose(0.0), 0.0)
    guard.update(pose(0.01), 0.01)
    broken = guard.update(pose(0.02, quat=(0, 0, 0, 0)), 0.02)
    assert (broken.state, broken.acquired_frames, broken.last_rejection) == ("acquiring", 0, "quat_norm")
    assert guard.update(pose(0.03), 0.03).acquired_frames == 1


def test_the_same_sample_ages_through_every_state() -> None:
    guard, t = acquired_guard()
    held = guard.update(None, t).sample
    assert held is not None
    expected = {0.0: "fresh", 0.049: "fresh", 0.051: "decelerate", 0.099: "decelerate", 0.101: "zero"}
    expected |= {0.99: "zero", 1.01: "lost"}
    for age_s, state in expected.items():
        result = guard.update(held, t + age_s)
        assert result.state == state, age_s
        assert result.age_s == pytest.approx(age_s)
        assert (result.sample is not None) == (state in ("fresh", "decelerate"))
    assert result.frame_number == 2


def test_a_repeated_sample_is_processed_once() -> None:
    guard = BodySampleGuard(SafetyConfig(reacquire_frames=3), LIMITS)
    bad = pose(0.0, position=(math.inf, 0, 0), frame=7)
    for tick in range(5):
        result = guard.update(bad, tick * DT)
    assert result.dropped["non_finite"] == 1
    # A fresh object with the same (receive time, frame number) is the same sample.
    guard.update(pose(0.0, position=(math.inf, 0, 0), frame=7), 0.05)
    assert guard.update(None, 0.06).dropped["non_finite"] == 1


def test_reset_forgets_the_reference_until_a_new_run() -> None:
    guard, t = acquired_guard()
    guard.reset()
    result = guard.update(None, t + DT)
    assert result.sample is None and result.state == "zero" and result.frame_number == 2
    states = [guard.update(pose(t + k * DT, frame=2 + k), t + k * DT).state for k in (2, 3, 4)]
    assert states == ["acquiring", "acquiring", "fresh"]


# -- body: validation ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("sample", "reason"),
    [
        (pose(0.1, position=(math.nan, 0, 0)), "non_finite"),
        (pose(0.1, position=(0, SIGNALLING_NAN, 0)), "non_finite"),
        (pose(0.1, quat=(0, 0, -math.inf, 1)), "non_finite"),
        (pose(math.nan), "non_finite"),
        (pose(0.1, position=(1e300, 0, 0)), "out_of_range"),
        (pose(0.1, position=(800.0, 800.0, 0)), "out_of_range"),
        (pose(0.1, quat=(0, 0, 0, 0)), "quat_norm"),
        (pose(0.1, quat=(0, 0, 1e-300, 0)), "quat_norm"),
        (pose(0.1, quat=(0, 0, 0, 1.02)), "quat_norm"),
        (pose(0.1, quat=(1e300, 0, 0, 1)), "quat_norm"),
        (pose(0.2), "future_stamp"),
        (pose(0.1, position=(0, 0)), "invalid"),
        (pose(0.1, position=[[0, 0, 1]]), "invalid"),
        (pose(0.1, position=("0", "0", "1")), "invalid"),
        (pose(0.1, quat=(0, 0, 0, 1j)), "invalid"),
        (pose(0.1, frame="7"), "invalid"),
        (pose(0.1, frame=True), "invalid"),
        (PoseSample(np.zeros(3), np.array(IDENTITY), None), "invalid"),  # type: ignore[arg-type]
        (PoseSample(np.zeros(3), np.array(IDENTITY), 0.1, math.inf), "non_finite"),
        (object(), "invalid"),
        ("garbage", "invalid"),
    ],
)
def test_each_bad_sample_is_dropped_and_counted(sample: object, reason: str) -> None:
    guard, _ = acquired_guard()
    result = guard.update(sample, 0.1)  # type: ignore[arg-type]
    assert result.dropped[reason] == 1 and sum(result.dropped.values()) == 1
    assert result.last_rejection == reason
    assert result.sample is not None and result.frame_number == 2  # the last good one is held


def test_a_property_that_raises_is_invalid() -> None:
    @dataclass
    class Hostile:
        receive_time_s: float = 0.1

        @property
        def position_in_world(self) -> np.ndarray:
            raise RuntimeError("boom")

    guard, _ = acquired_guard()
    assert guard.update(Hostile(), 0.1).dropped["invalid"] == 1  # type: ignore[arg-type]


def test_a_nearly_unit_quaternion_is_normalised() -> None:
    guard = BodySampleGuard(SafetyConfig(reacquire_frames=1), LIMITS)
    result = guard.update(pose(0.0, quat=(0.0, 0.0, 0.0, 1.008)), 0.0)
    assert result.sample is not None
    np.testing.assert_allclose(result.sample.quat_xyzw, IDENTITY)
    assert not result.sample.quat_xyzw.flags.writeable


def test_a_sign_flip_is_accepted_without_a_spike() -> None:
    guard, t = acquired_guard()
    flipped = guard.update(
        pose(t + DT, quat=(0.0, 0.0, -0.0871557, -0.9961947), frame=3), t + DT
    )  # -q(10 deg)
    assert flipped.sample is not None and flipped.dropped["jump"] == 0
    np.testing.assert_allclose(flipped.sample.quat_xyzw, quat_about_z(10.0), atol=1e-6)


def test_numpy_frame_numbers_and_a_mutated_input_array() -> None:
    guard = BodySampleGuard(SafetyConfig(reacquire_frames=2), LIMITS)
    position = np.array([0.0, 0.0, 1.0])
    for k in range(3):
        result = guard.update(pose(k * DT, position, frame=np.int64(k)), k * DT)
    assert result.state == "fresh" and result.frame_number == 2 and type(result.frame_number) is int
    position[:] = math.nan  # the adapter reuses its buffer: the guard holds its own copy
    assert result.sample is not None and np.all(np.isfinite(result.sample.position_in_world))


def test_a_non_finite_tick_time_uses_nothing() -> None:
    guard, t = acquired_guard()
    result = guard.update(pose(t + DT, frame=3), math.nan)
    assert result.sample is None and result.state == "lost"


def test_an_older_sample_is_out_of_order() -> None:
    guard, t = acquired_guard()
    result = guard.update(pose(t - DT, frame=99), t + DT)
    assert result.dropped["out_of_order"] == 1 and result.frame_number == 2


# -- body: jumps ---------------------------------------------------------------------------------


def test_a_position_or_angle_jump_is_rejected_and_the_reference_kept() -> None:
    guard, t = acquired_guard()
    # 10 ms after the last frame: 5 cm + 2 m/s x 10 ms = 7 cm and 30 + 3.6 deg are allowed.
    moved = guard.update(pose(t + DT, position=(0.08, 0.0, 1.0)), t + DT)
    assert (moved.last_rejection, moved.frame_number) == ("jump", 2)
    turned = guard.update(pose(t + 2 * DT, quat=quat_about_z(40.0)), t + 2 * DT)
    assert (turned.dropped["jump"], turned.frame_number) == (2, 2)
    small = guard.update(
        pose(t + 3 * DT, position=(0.04, 0.0, 1.0), quat=quat_about_z(25), frame=5), t + 3 * DT
    )
    assert small.frame_number == 5 and small.last_rejection is None


def test_the_jump_allowance_grows_with_daemon_time_up_to_the_cap() -> None:
    safety = SafetyConfig()
    assert jump_allowance(safety, 0.0) == (0.05, 30.0)  # frames received together: the base
    assert jump_allowance(safety, 0.01) == pytest.approx((0.07, 33.6))
    assert jump_allowance(safety, 0.05) == pytest.approx((0.15, 48.0))
    assert jump_allowance(safety, 0.2) == (0.15, 60.0)  # the caps, whatever the time
    assert jump_allowance(safety, -1.0) == jump_allowance(safety, math.nan) == (0.05, 30.0)


@pytest.mark.parametrize(
    "keys",
    [
        {"jump_position_m": 0.2},  # above the 0.15 m cap
        {"jump_angle_deg": 90.0, "jump_angle_cap_deg": 60.0},
        {"max_body_speed_m_s": 0.0},
        {"max_body_turn_rate_deg_s": -1.0},
        {"jump_position_cap_m": 2.0},
    ],
    ids=lambda keys: next(iter(keys)),
)
def test_the_jump_rule_keys_are_validated(keys: dict[str, float]) -> None:
    with pytest.raises(ValidationError, match=next(iter(keys))):
        SafetyConfig(**keys)


def test_the_frame_counter_widens_nothing() -> None:
    guard, t = acquired_guard()
    # A sender that says it skipped frames does not buy a wider threshold: 40 cm "over 10 frames"
    # and 24 cm "over 5 frames", each 10 ms after the last frame, are jumps.
    inflated = guard.update(pose(t + DT, position=(0.4, 0.0, 1.0), frame=12), t + DT)
    assert (inflated.last_rejection, inflated.frame_number) == ("jump", 2)
    inflated = guard.update(pose(t + 2 * DT, position=(0.24, 0.0, 1.0), frame=17), t + 2 * DT)
    assert (inflated.last_rejection, inflated.frame_number) == ("jump", 2)
    # Time on the daemon clock does: 10 cm after 30 ms without frames is a body at human speed ...
    gap = guard.update(pose(t + 5 * DT, position=(0.1, 0.0, 1.0), frame=3), t + 5 * DT)
    assert (gap.last_rejection, gap.frame_number) == (None, 3)
    # ... up to the cap: 20 cm after 90 ms more is beyond 15 cm, however slow the frames.
    capped = guard.update(pose(t + 14 * DT, position=(0.3, 0.0, 1.0), frame=4), t + 14 * DT)
    assert (capped.last_rejection, capped.frame_number) == ("jump", 3)


def test_the_allowance_counts_from_the_last_frame_received_not_from_the_reference() -> None:
    guard, t = acquired_guard()
    # A swap 10 cm away, streamed every 10 ms: each frame is 10 ms after the last one received, so
    # each is a jump (7 cm allowed), though 10 cm is within reach 30 ms after the reference.
    for k in range(1, 5):
        result = guard.update(pose(t + k * DT, position=(0.1, 0.0, 1.0), frame=2 + k), t + k * DT)
        assert (result.last_rejection, result.frame_number) == ("jump", 2)


def test_a_lasting_jump_goes_stale_then_is_reacquired_where_it_is() -> None:
    guard, t = acquired_guard()
    elsewhere = (0.7, 0.0, 1.0)  # beyond the cap: a jump whatever the time elapsed
    states = []
    for k in range(1, 16):
        now = t + k * DT
        result = guard.update(pose(now, position=elsewhere, frame=2 + k), now)
        states.append(result.state)
    assert states[:4] == ["fresh"] * 4  # the held sample, ageing
    assert states.index("decelerate") < states.index("acquiring") and states[-1] == "fresh"
    assert result.sample is not None
    np.testing.assert_allclose(result.sample.position_in_world, elsewhere)


# -- body: properties ----------------------------------------------------------------------------

WILD = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, SIGNALLING_NAN, 0.0, 1e-300])
COORD = st.one_of(st.floats(-2.0, 2.0), WILD)


@st.composite
def body_steps(draw: st.DrawFn) -> list[tuple[str, float, object]]:
    steps: list[tuple[str, float, object]] = []
    t = 0.0
    position = np.array([0.0, 0.0, 1.0])
    angle_deg = 0.0
    frame = 0
    for _ in range(draw(st.integers(1, 60))):
        t += draw(st.sampled_from([0.0, 0.002, 0.008, 0.01, 0.03, 0.07, 0.12, 0.5, 1.5]))
        kind = draw(st.sampled_from(["good"] * 6 + ["jump", "flip", "bad", "repeat", "none", "reset", "odd"]))
        frame += draw(st.integers(-1, 3))
        delay = draw(st.sampled_from([0.0, 0.0, 0.005, 0.06, 0.2, -0.001]))  # negative: a future stamp
        number = draw(st.one_of(st.none(), st.just(frame)))
        if kind in ("good", "flip"):
            position = position + draw(st.floats(-0.03, 0.03)) * np.ones(3)
            angle_deg += draw(st.floats(-20.0, 20.0))
            quat = np.array(quat_about_z(angle_deg)) * draw(st.floats(0.995, 1.005))
            steps.append(("sample", t, pose(t - delay, position, -quat if kind == "flip" else quat, number)))
        elif kind == "jump":
            jumped = position + np.array(draw(st.tuples(*[st.floats(-1.0, 1.0)] * 3)))
            steps.append(
                ("sample", t, pose(t - delay, jumped, quat_about_z(draw(st.floats(-180, 180))), number))
            )
        elif kind == "bad":
            raw_position = draw(st.tuples(COORD, COORD, COORD))
            raw_quat = draw(st.tuples(COORD, COORD, COORD, COORD))
            steps.append(("sample", t, pose(t - delay, raw_position, raw_quat, number)))
        elif kind == "odd":
            broken = PoseSample(None, None, None)  # type: ignore[arg-type]
            odd = draw(st.sampled_from([object(), "x", broken, pose(t, (1, 2), IDENTITY)]))
            steps.append(("sample", t, odd))
        else:
            steps.append((kind, t, None))
    return steps


@pytest.mark.slow
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(steps=body_steps(), frames=st.integers(1, 4))
def test_body_guard_invariants(steps: list[tuple[str, float, object]], frames: int) -> None:
    safety = SafetyConfig(reacquire_frames=frames)
    guard = BodySampleGuard(safety, LIMITS)
    last_sample: object = None
    previous: BodyGuardResult | None = None
    returned_quat: np.ndarray | None = None
    dropped_before = 0
    latest_now = -math.inf
    for kind, now, sample in steps:
        # The guard judges a reference stale once it has seen it old, even if a later tick's time
        # goes backwards: so does this check.
        latest_now = max(latest_now, now) if math.isfinite(now) else latest_now
        if kind == "sample":
            last_sample = sample
        elif kind == "reset":
            guard.reset()
            previous = None
        result = guard.update(None if kind == "none" else last_sample, now)  # type: ignore[arg-type]
        assert sum(result.dropped.values()) >= dropped_before
        dropped_before = sum(result.dropped.values())
        out = result.sample
        if out is None:
            previous = None  # a gap: the next returned sample may be a re-acquired one
            # ... whose sign follows the samples accepted (but not returned) during the gap.
            returned_quat = None
            continue
        assert result.state in ("fresh", "decelerate")
        assert np.all(np.isfinite(out.position_in_world)) and np.all(np.isfinite(out.quat_xyzw))
        assert abs(float(np.linalg.norm(out.quat_xyzw)) - 1.0) < 1e-9
        assert float(np.linalg.norm(out.position_in_world)) <= 1000.0
        assert now - out.receive_time_s <= LIMITS.zero_s and out.receive_time_s <= now + 1e-6
        if returned_quat is not None:
            assert float(np.dot(out.quat_xyzw, returned_quat)) >= 0.0
        returned_quat = out.quat_xyzw
        reference = previous.sample if previous is not None else None
        if reference is not None and latest_now - reference.receive_time_s <= LIMITS.zero_s:  # tracking
            # The jump rule, whatever the frame numbers: within what a body does in the time elapsed.
            allowed_m, allowed_deg = jump_allowance(safety, out.receive_time_s - reference.receive_time_s)
            step_m = float(np.linalg.norm(out.position_in_world - reference.position_in_world))
            cos_half = min(abs(float(np.dot(out.quat_xyzw, reference.quat_xyzw))), 1.0)
            assert step_m <= allowed_m + 1e-12
            assert math.degrees(2 * math.acos(cos_half)) <= allowed_deg + 1e-9
        previous = result


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(
    values=st.lists(
        st.tuples(
            st.one_of(st.floats(allow_nan=True), WILD),
            st.one_of(st.none(), st.integers(), st.text(max_size=2)),
            st.lists(COORD, max_size=5),
            st.lists(COORD, max_size=5),
        ),
        max_size=20,
    )
)
def test_body_guard_never_raises_on_any_time_or_shape(
    values: list[tuple[float, object, list[float], list[float]]],
) -> None:
    guard = BodySampleGuard(SafetyConfig(reacquire_frames=1), LIMITS)
    for now, frame, position, quat in values:
        result = guard.update(PoseSample(position, quat, now, None, frame), now)  # type: ignore[arg-type]
        assert result.sample is None or bool(np.all(np.isfinite(result.sample.position_in_world)))


# -- joystick ------------------------------------------------------------------------------------


def stick(t: float, deflection: object = (0.5, 0.0, 0.0), buttons: object = ()) -> JoystickSample:
    return JoystickSample(np.asarray(deflection), buttons, t)  # type: ignore[arg-type]


def joystick_guard() -> JoystickSampleGuard:
    return JoystickSampleGuard(SafetyConfig(), JOYSTICK_LIMITS, deadband=0.08)


def test_joystick_first_seen_deflected_is_gated_until_rest() -> None:
    """A stick already pushed when the daemon first hears it counts only after it was let go."""
    guard = joystick_guard()
    pushed = guard.update(stick(0.01), None, 0.01)
    assert (pushed.state, pushed.needs_rest) == ("fresh", True) and not np.any(pushed.deflection)
    rest = guard.update(stick(0.02, (0.05, -0.08, 0.0), (True, False)), None, 0.02)
    assert (rest.state, rest.needs_rest, rest.raw_at_rest, rest.buttons) == (
        "at_rest",
        False,
        True,
        (True, False),
    )
    moving = guard.update(stick(0.03), None, 0.03)
    np.testing.assert_array_equal(moving.deflection, (0.5, 0.0, 0.0))
    assert not moving.deflection.flags.writeable


def test_a_joystick_silent_since_the_start_counts_from_its_first_push() -> None:
    """A SpaceMouse says nothing until touched: silence since the start is rest, so the first push
    after arming moves the point (it is not swallowed by the rest gate)."""
    guard = joystick_guard()
    start = guard.update(None, None, 0.0)
    assert (start.state, start.needs_rest, start.buttons, start.age_s) == ("missing", False, (), None)
    moving = guard.update(stick(0.01), None, 0.01)
    assert (moving.state, moving.needs_rest) == ("fresh", False)
    np.testing.assert_array_equal(moving.deflection, (0.5, 0.0, 0.0))
    # After a stop the gate closes again and only a report at rest opens it.
    guard.require_rest()
    gated = guard.update(stick(0.02), None, 0.02)
    assert gated.needs_rest and not np.any(gated.deflection)


def test_a_resting_joystick_may_be_silent_forever() -> None:
    guard = joystick_guard()
    rest = stick(0.0, (0.0, 0.0, 0.0))
    for now in (0.0, 1.0, 100.0):
        result = guard.update(rest, None, now)
        assert (result.state, result.needs_rest) == ("at_rest", False)


def test_a_non_zero_value_ages_and_then_needs_rest() -> None:
    guard = joystick_guard()
    guard.update(stick(0.0, (0, 0, 0)), None, 0.0)
    held = stick(0.01)
    ages = {0.09: "fresh", 0.12: "decelerate", 0.2: "zero", 1.2: "lost"}
    assert np.any(guard.update(held, None, 0.01).deflection)
    for age_s, state in ages.items():
        result = guard.update(held, None, 0.01 + age_s)
        assert result.state == state
        assert np.any(result.deflection) == (state == "fresh")
    # Refreshed again, it stays gated until the device has been at rest.
    again = guard.update(stick(1.3), None, 1.3)
    assert (again.state, again.needs_rest) == ("fresh", True) and not np.any(again.deflection)


def test_unplugged_mid_motion_gates_until_rest() -> None:
    guard = joystick_guard()
    guard.update(stick(0.0, (0, 0, 0)), None, 0.0)
    assert np.any(guard.update(stick(0.01), None, 0.01).deflection)
    unplugged = guard.update(None, "unplugged", 0.02)
    assert (unplugged.state, unplugged.health, unplugged.needs_rest) == ("unhealthy", "unplugged", True)
    assert not np.any(unplugged.deflection)
    replugged = guard.update(stick(0.5), None, 0.5)
    assert replugged.needs_rest and not np.any(replugged.deflection)


def test_require_rest_gates_a_held_stick_but_not_a_resting_one() -> None:
    guard = joystick_guard()
    guard.update(stick(0.0, (0, 0, 0)), None, 0.0)
    held = stick(0.01)
    guard.update(held, None, 0.01)
    guard.require_rest()
    assert guard.update(held, None, 0.02).needs_rest
    guard.update(stick(0.03, (0, 0, 0)), None, 0.03)
    guard.require_rest()
    assert not guard.update(None, None, 0.04).needs_rest  # its last report is at rest: it is at rest


@pytest.mark.parametrize(
    ("sample", "reason"),
    [
        (stick(0.1, (math.nan, 0, 0)), "non_finite"),
        (stick(0.1, (0, SIGNALLING_NAN, 0)), "non_finite"),
        (stick(0.1, (0, 0, 1.6)), "out_of_range"),
        (stick(0.1, (0, 0)), "invalid"),
        (stick(0.1, (0, 0, 0), ("yes",)), "invalid"),
        (stick(0.1, (0, 0, 0), (2,)), "invalid"),
        (stick(0.1, (0, 0, 0), "10"), "invalid"),
        (stick(0.5), "future_stamp"),
        (stick(-1.0), "out_of_order"),
        (JoystickSample(np.zeros(3), (), math.inf), "non_finite"),
        (object(), "invalid"),
    ],
)
def test_each_bad_joystick_sample_is_dropped_and_its_buttons_ignored(sample: object, reason: str) -> None:
    guard = joystick_guard()
    guard.update(stick(0.0, (0, 0, 0), (False, True)), None, 0.0)
    result = guard.update(sample, None, 0.1)  # type: ignore[arg-type]
    assert result.dropped[reason] == 1 and sum(result.dropped.values()) == 1
    assert set(result.dropped) == set(JOYSTICK_DROP_REASONS)
    assert (result.state, result.buttons) == ("at_rest", (False, True))


def test_a_zero_deadband_still_has_a_rest() -> None:
    guard = JoystickSampleGuard(SafetyConfig(), JOYSTICK_LIMITS, deadband=0.0)
    assert not guard.update(stick(0.0, (0, 0, 0)), None, 0.0).needs_rest
    with pytest.raises(ValueError, match="deadband"):
        JoystickSampleGuard(SafetyConfig(), JOYSTICK_LIMITS, deadband=math.nan)


JOY_VALUE = st.one_of(st.floats(-2.0, 2.0), WILD, st.sampled_from([0.0, 0.01, -0.05]))


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            st.sampled_from([0.0, 0.005, 0.01, 0.05, 0.2, 1.5]),
            st.sampled_from(["new", "new", "rest", "repeat", "none", "require_rest"]),
            st.tuples(JOY_VALUE, JOY_VALUE, JOY_VALUE),
            st.sampled_from([None, None, None, "unplugged"]),
            st.sampled_from([0.0, 0.0, 0.02, -0.01]),
        ),
        max_size=50,
    )
)
def test_joystick_guard_invariants(
    steps: list[tuple[float, str, tuple[float, float, float], str | None, float]],
) -> None:
    safety = SafetyConfig()
    guard = JoystickSampleGuard(safety, JOYSTICK_LIMITS, deadband=0.08)
    now = 0.0
    last: JoystickSample | None = None
    for dt, kind, deflection, health, delay in steps:
        now += dt
        if kind == "new":
            last = stick(now - delay, deflection, (True,))
        elif kind == "rest":
            last = stick(now - delay, (0.0, 0.0, 0.0))
        elif kind == "require_rest":
            guard.require_rest()
        result = guard.update(None if kind == "none" else last, health, now)
        usable = result.deflection
        assert usable.shape == (3,) and np.all(np.isfinite(usable))
        assert np.all(np.abs(usable) <= safety.joystick_limit)
        if result.needs_rest or result.state != "fresh" or health is not None:
            assert not np.any(usable)
        if np.any(usable):
            assert result.age_s is not None and result.age_s <= JOYSTICK_LIMITS.decelerate_s
