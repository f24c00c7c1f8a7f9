"""daemon.limit.output_limiter: each stage alone, then property tests over command sequences.

The property tests run the real Gen3 and Jaco 2 models: arbitrary raw commands (NaN, infinities, 1e300,
a signalling NaN, spikes), stop flags and dt values (0, negative, huge, NaN), the joints integrated from
the output exactly (``q += out * h``). What they check is what the module promises, stated as tested:

- every output is finite, every joint under its cap (+1e-12), the linear and angular effector speeds under
  theirs at the current Jacobian (+1e-9);
- ``out = g * r`` for one ``g`` in [0, 1] and an ``r`` within ``A * h`` of the previous command on every
  joint (``A = max(joint_acceleration, stop_deceleration)``, +1e-9); ``g = 1`` unless ``output_rescaled``;
  when running (not stopping, no joint limit acting) the step is within ``joint_acceleration * h``;
- a stop reaches exactly zero within ``ceil(max|v0| / (stop_deceleration * h)) + 1`` ticks;
- a joint that starts inside its limits never passes them; motion away from a limit is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from daemon.config.models import Config
from daemon.control.allowed_space import Box
from daemon.control.resolved_rate import damped_least_squares
from daemon.control.robot_model import RobotModel
from daemon.limit.output_limiter import (
    OutputLimits,
    clamped_dt_s,
    joint_limit_margins_rad,
    limit_command,
    limit_joint_margins,
    limit_rate,
    sanitize_target,
    speed_cap_scale,
)

SIGNALLING_NAN = struct.unpack("<d", struct.pack("<Q", 0x7FF0000000000001))[0]
MODEL_NAMES = ("gen3", "jaco2")
PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _limits(model: RobotModel) -> OutputLimits:
    return OutputLimits.from_config(Config(), model)


def _jacobian_at(model: RobotModel) -> Callable[[np.ndarray], np.ndarray]:
    return lambda q: model.effector_pose_and_jacobian(q)[1]


def _run(
    model: RobotModel,
    limits: OutputLimits,
    raw: np.ndarray,
    previous: np.ndarray,
    q: np.ndarray,
    dt_s: float = 0.005,
    stopping: bool = False,
) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """One limiter call at ``q``; returns the command, the reasons and the Jacobian used."""
    pose, jacobian = model.effector_pose_and_jacobian(q)
    result = limit_command(
        raw, previous, dt_s, q, jacobian, pose.position, stopping, limits, _jacobian_at(model)
    )
    assert not result.non_finite
    return result.joint_velocities_rad_s, result.reasons, jacobian


def assert_scaled_step(out: np.ndarray, previous: np.ndarray, reach: float, tol: float = 1e-9) -> None:
    """There is a ``g`` in [0, 1] with ``out = g * r`` and ``|r_i - previous_i| <= reach`` (+tol) on every
    joint. Each joint bounds ``g`` linearly (``g * lo_i <= out_i <= g * hi_i``): the interval must be
    non-empty."""
    g_low, g_high = 0.0, 1.0
    for o, p in zip(out.tolist(), previous.tolist(), strict=True):
        lo, hi = p - reach - tol, p + reach + tol
        if hi > 0.0:
            g_low = max(g_low, o / hi)
        elif hi < 0.0:
            g_high = min(g_high, o / hi)
        else:
            assert o <= 0.0
        if lo < 0.0:
            g_low = max(g_low, o / lo)
        elif lo > 0.0:
            g_high = min(g_high, o / lo)
        else:
            assert o >= 0.0
    assert g_low <= g_high + 1e-12, (out, previous, reach)


# Stage 0 ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, SIGNALLING_NAN])
def test_sanitize_turns_a_non_finite_command_into_zero(bad: float) -> None:
    caps = np.full(3, 0.5)
    result = sanitize_target(np.array([0.1, bad, 0.2]), False, caps)
    assert_array_equal(result.target_rad_s, np.zeros(3))
    assert result.reasons == ("command_non_finite",)
    assert result.non_finite


def test_sanitize_scales_a_huge_command_into_the_caps_keeping_its_direction() -> None:
    caps = np.array([0.5, 0.5, 0.25])
    result = sanitize_target(np.array([1e300, -5e299, 1e300]), False, caps)
    assert_allclose(result.target_rad_s, [0.25, -0.125, 0.25])
    with np.errstate(all="raise"):  # no overflow on the way, even next to the largest float
        largest = sanitize_target(np.array([1.7e308, -1.7e308, 0.0]), False, caps)
    assert_allclose(largest.target_rad_s, [0.5, -0.5, 0.0])
    assert result.reasons == ("joint_speed_capped",)
    assert not result.non_finite


def test_sanitize_zeroes_the_target_when_stopping_and_passes_a_small_command() -> None:
    caps = np.full(2, 0.5)
    assert_array_equal(sanitize_target(np.array([0.3, 0.1]), True, caps).target_rad_s, [0.0, 0.0])
    small = sanitize_target(np.array([0.3, -0.1]), False, caps)
    assert_array_equal(small.target_rad_s, [0.3, -0.1])
    assert small.reasons == ()


# Stage 1 ------------------------------------------------------------------------------------------


def test_margins_are_the_base_at_rest_and_the_braking_distance_at_speed() -> None:
    margins = joint_limit_margins_rad(np.array([0.0, 0.5, -3.0]), 0.1, 2.0, 2.0, 0.01)
    reachable = np.array([0.02, 0.52, 3.02])
    assert_allclose(margins, np.maximum(0.1, reachable**2 / 4.0 + reachable * 0.01))
    assert margins[0] == 0.1 and margins[2] > 2.0


def test_motion_toward_a_near_limit_is_removed_and_motion_away_allowed() -> None:
    lower = np.array([-1.0, -1.0, -np.inf, -1.0])
    upper = np.array([1.0, 1.0, np.inf, 1.0])
    q = np.array([0.95, -0.95, 1e6, 0.0])  # near upper, near lower, continuous, middle
    margins = np.full(4, 0.1)
    toward = limit_joint_margins(np.array([0.2, -0.2, 0.2, 0.2]), np.zeros(4), q, lower, upper, margins)
    assert_array_equal(toward.target_rad_s, [0.0, 0.0, 0.2, 0.2])
    assert toward.reasons == ("joint_limit:1", "joint_limit:2")
    assert_array_equal(toward.inside_margin, [True, True, False, False])
    assert not toward.braking.any()
    away = limit_joint_margins(np.array([-0.2, 0.2, -0.2, -0.2]), np.zeros(4), q, lower, upper, margins)
    assert_array_equal(away.target_rad_s, [-0.2, 0.2, -0.2, -0.2])
    assert away.reasons == ()


def test_a_joint_still_moving_toward_its_limit_is_marked_braking() -> None:
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    result = limit_joint_margins(
        np.array([-0.1, 0.0]), np.array([0.3, 0.3]), np.array([0.95, 0.0]), lower, upper, np.full(2, 0.1)
    )
    assert_array_equal(result.braking, [True, False])
    assert result.reasons == ("joint_limit:1",)  # the limit acts even though the target is already away


# Stage 4 ------------------------------------------------------------------------------------------


def test_speed_caps_scale_uniformly_and_name_the_cap(gen3: RobotModel) -> None:
    limits = _limits(gen3)
    _, jacobian = gen3.effector_pose_and_jacobian(gen3.start_joint_positions_rad)
    joint_heavy = np.zeros(7)
    joint_heavy[6] = 1.0  # the last joint only turns the effector: a joint and an angular cap
    scale, reasons = speed_cap_scale(joint_heavy, jacobian, limits)
    assert scale == pytest.approx(0.5)
    assert reasons == ("joint_speed_capped", "angular_speed_capped")
    linear = damped_least_squares(jacobian, np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0]), 1e-4)
    scale, reasons = speed_cap_scale(linear, jacobian, limits)
    assert "cartesian_speed_capped" in reasons
    assert np.linalg.norm(jacobian[:3] @ (linear * scale)) == pytest.approx(0.15)
    assert speed_cap_scale(linear * 0.1, jacobian, limits) == (1.0, ())
    assert speed_cap_scale(np.full(7, np.nan), jacobian, limits)[0] == 0.0


# Stage 5 ------------------------------------------------------------------------------------------


def test_rate_limit_is_one_uniform_step_toward_the_target() -> None:
    no_brake = np.zeros(3, dtype=bool)
    out, limited = limit_rate(np.array([1.0, 0.5, 0.0]), np.zeros(3), 0.01, 1.0, no_brake, 2.0)
    assert limited
    assert_allclose(out, [0.01, 0.005, 0.0])  # the direction of the change is kept
    target = np.array([0.1, -0.2, 0.3])
    out, limited = limit_rate(target, target + 0.001, 0.01, 1.0, no_brake, 2.0)
    assert not limited
    assert_array_equal(out, target)  # reached exactly, not to an ulp
    out, _ = limit_rate(target, np.zeros(3), 0.0, 1.0, no_brake, 2.0)
    assert_array_equal(out, np.zeros(3))  # no time, no change


def test_braking_joints_step_on_their_own_at_the_stop_deceleration() -> None:
    braking = np.array([True, False])
    # Joint 2 must change a lot, which would slow a uniform step of joint 1 to a crawl.
    out, limited = limit_rate(np.array([0.0, 0.5]), np.array([0.3, -0.5]), 0.01, 1.0, braking, 2.0)
    assert limited
    assert_allclose(out, [0.3 - 0.02, -0.5 + 0.01])


@pytest.mark.parametrize(
    ("dt_s", "expected"),
    [(0.005, 0.005), (0.0, 0.0), (-1.0, 0.0), (1e9, 0.01), (math.inf, 0.01), (math.nan, 0.0)],
)
def test_dt_is_clamped(dt_s: float, expected: float) -> None:
    assert clamped_dt_s(dt_s, 0.01) == expected


# The whole limiter, deterministic cases ---------------------------------------------------------------


def test_limits_from_config_take_the_smaller_joint_cap_and_two_ticks(gen3: RobotModel) -> None:
    limits = _limits(gen3)
    config = Config()
    assert_array_equal(
        limits.joint_speed_rad_s,
        np.minimum(gen3.velocity_limits_rad_s, config.control.joint_speed_limit_rad_s),
    )
    assert limits.max_dt_s == pytest.approx(2.0 / config.loop.rate_hz)
    assert limits.workspace.contains(gen3.effector_pose(gen3.start_joint_positions_rad).position)
    with pytest.raises(ValueError, match="stop_deceleration_rad_s2"):
        dataclasses.replace(limits, stop_deceleration_rad_s2=0.0)
    with pytest.raises(ValueError, match="singularity"):
        dataclasses.replace(limits, singularity_halt_at=10.0)


@pytest.mark.parametrize("where", ["joints", "jacobian", "position"])
def test_untrusted_state_gives_exactly_zero(gen3: RobotModel, where: str) -> None:
    q = gen3.start_joint_positions_rad
    pose, jacobian = gen3.effector_pose_and_jacobian(q)
    position = pose.position.copy()
    q = q.copy()
    {"joints": q, "jacobian": jacobian, "position": position}[where].flat[1] = np.nan
    result = limit_command(
        np.full(7, 0.1),
        np.full(7, 0.2),
        0.005,
        q,
        jacobian,
        position,
        False,
        _limits(gen3),
        _jacobian_at(gen3),
    )
    assert_array_equal(result.joint_velocities_rad_s, np.zeros(7))
    assert result.non_finite
    assert result.reasons == ("state_non_finite",)


def test_a_non_finite_previous_command_counts_as_zero(gen3: RobotModel) -> None:
    limits = _limits(gen3)
    q = gen3.start_joint_positions_rad
    pose, jacobian = gen3.effector_pose_and_jacobian(q)
    previous = np.full(7, np.nan)
    result = limit_command(
        np.full(7, 0.3), previous, 0.005, q, jacobian, pose.position, False, limits, _jacobian_at(gen3)
    )
    assert result.non_finite
    assert "previous_non_finite" in result.reasons
    assert np.max(np.abs(result.joint_velocities_rad_s)) <= limits.joint_acceleration_rad_s2 * 0.005 + 1e-12


def test_wrong_shapes_are_a_programming_error(gen3: RobotModel) -> None:
    q = gen3.start_joint_positions_rad
    pose, jacobian = gen3.effector_pose_and_jacobian(q)
    with pytest.raises(ValueError, match="7 joint values"):
        limit_command(
            np.zeros(6),
            np.zeros(7),
            0.005,
            q,
            jacobian,
            pose.position,
            False,
            _limits(gen3),
            _jacobian_at(gen3),
        )


def test_the_final_guard_rescales_a_previous_command_too_fast_under_the_new_jacobian(
    gen3: RobotModel,
) -> None:
    limits = _limits(gen3)
    q = gen3.start_joint_positions_rad
    _, jacobian = gen3.effector_pose_and_jacobian(q)
    # A command exactly at the Cartesian cap, then 3 times faster: as if the Jacobian had grown.
    direction = damped_least_squares(jacobian, np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), 1e-4)
    previous = 3.0 * direction * (0.15 / np.linalg.norm(jacobian[:3] @ direction))
    out, reasons, _ = _run(gen3, limits, previous, previous, q)
    assert "output_rescaled" in reasons
    assert np.linalg.norm(jacobian[:3] @ out) <= 0.15 + 1e-9
    assert_scaled_step(out, previous, limits.joint_acceleration_rad_s2 * 0.005)
    assert np.all(np.abs(out) <= np.abs(previous))  # only closer to zero


def test_motion_away_from_a_joint_limit_is_allowed_and_toward_it_is_not(gen3: RobotModel) -> None:
    limits = _limits(gen3)
    q = gen3.start_joint_positions_rad.copy()
    q[1] = gen3.upper_limits_rad[1] - 0.05  # joint 2, inside its margin
    toward = np.zeros(7)
    toward[1] = 0.1  # slow enough for the Cartesian cap
    out, reasons, _ = _run(gen3, limits, toward, np.zeros(7), q)
    assert out[1] == 0.0 and "joint_limit:2" in reasons
    previous = np.zeros(7)
    for _ in range(100):
        previous, reasons, _ = _run(gen3, limits, -toward, previous, q)
    assert previous[1] == pytest.approx(-0.1), reasons
    assert not any(reason.startswith("joint_limit") for reason in reasons)


# Property tests -------------------------------------------------------------------------------------

finite_value = st.floats(-3.0, 3.0)
wild_value = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, SIGNALLING_NAN, 1e300, -1e300, 1e-320, 0.0]),
)
dt_value = st.one_of(
    st.floats(0.0005, 0.02),
    st.sampled_from([0.005, 0.0, -0.005, -1e9, 1e9, math.inf, math.nan]),
)


def raw_commands(n: int) -> st.SearchStrategy[list[float]]:
    finite = st.lists(finite_value, min_size=n, max_size=n)
    # A spike: one joint asked for something absurd, the rest ordinary.
    spike = st.tuples(finite, st.integers(0, n - 1), st.sampled_from([1e300, -1e6, 1e3])).map(
        lambda t: [t[2] if i == t[1] else v for i, v in enumerate(t[0])]
    )
    return st.one_of(finite, finite, spike, st.lists(wild_value, min_size=n, max_size=n))


# The joint whose angle near a value makes each arm singular (Gen3: the elbow straight; Jaco 2: the wrist).
SINGULAR_JOINT = {"gen3": (3, 0.0), "jaco2": (4, math.pi)}


def _scenario(model: RobotModel, data: st.DataObject) -> tuple[OutputLimits, np.ndarray, np.ndarray]:
    """A start state that puts every stage to work: joints moved from the start pose (sometimes near a
    singularity or a joint limit), a workspace face and a keep-out box a few cm from the effector (sometimes
    already crossed), and a previous command at an arbitrary speed within the caps."""
    n = model.joint_count
    q = model.start_joint_positions_rad + np.array(
        data.draw(st.lists(st.floats(-0.3, 0.3), min_size=n, max_size=n))
    )
    if data.draw(st.booleans()):
        joint, angle = SINGULAR_JOINT[model.name]
        q[joint] = angle + data.draw(st.floats(-0.6, 0.6))
    if data.draw(st.booleans()):
        joint = data.draw(st.sampled_from(np.flatnonzero(np.isfinite(model.lower_limits_rad)).tolist()))
        q[joint] = model.upper_limits_rad[joint] - data.draw(st.floats(0.0, 0.2))
    q = np.clip(q, model.lower_limits_rad, model.upper_limits_rad)
    pose, jacobian = model.effector_pose_and_jacobian(q)
    start = pose.position
    to_face = data.draw(st.floats(-0.01, 0.05))
    to_box = data.draw(st.floats(-0.02, 0.05))
    limits = dataclasses.replace(
        _limits(model),
        workspace=Box(start - 0.5, start + np.array([to_face, 0.5, 0.5])),
        keep_out=(Box(start + np.array([-0.2, to_box, -0.2]), start + np.array([0.2, 0.3, 0.2])),),
    )
    previous = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n)))
    scale, _ = speed_cap_scale(previous, jacobian, limits)
    # Up to 1.5 times the caps: a previous command may exceed them (the Jacobian changed under it).
    return limits, q, previous * scale * data.draw(st.floats(0.0, 1.5))


@pytest.mark.slow
@pytest.mark.parametrize("name", MODEL_NAMES)
@PROPERTY
@given(data=st.data())
def test_every_output_holds_the_caps_and_the_rate_limit(
    models: dict[str, RobotModel], name: str, data: st.DataObject
) -> None:
    model = models[name]
    limits, q, previous = _scenario(model, data)
    n = model.joint_count
    steps = data.draw(st.lists(st.tuples(raw_commands(n), st.booleans(), dt_value), min_size=1, max_size=30))
    largest_acceleration = max(limits.joint_acceleration_rad_s2, limits.stop_deceleration_rad_s2)
    for raw_values, stopping, dt_s in steps:
        raw = np.array(raw_values)
        pose, jacobian = model.effector_pose_and_jacobian(q)
        result = limit_command(
            raw, previous, dt_s, q, jacobian, pose.position, stopping, limits, _jacobian_at(model)
        )
        out = result.joint_velocities_rad_s
        h = clamped_dt_s(dt_s, limits.max_dt_s)
        assert np.isfinite(out).all()
        assert result.non_finite == (not np.isfinite(raw).all())
        assert np.all(np.abs(out) <= limits.joint_speed_rad_s + 1e-12)
        assert np.linalg.norm(jacobian[:3] @ out) <= limits.cartesian_speed_m_s + 1e-9
        assert np.linalg.norm(jacobian[3:] @ out) <= limits.angular_speed_rad_s + 1e-9
        assert_scaled_step(out, previous, largest_acceleration * h)
        if "output_rescaled" not in result.reasons:
            assert np.all(np.abs(out - previous) <= largest_acceleration * h + 1e-9)
            if not stopping and not any(r.startswith("joint_limit") for r in result.reasons):
                assert np.all(np.abs(out - previous) <= limits.joint_acceleration_rad_s2 * h + 1e-9)
        q = q + out * h
        previous = out


@pytest.mark.slow
@pytest.mark.parametrize("name", MODEL_NAMES)
@PROPERTY
@given(data=st.data())
def test_a_stop_reaches_exactly_zero_in_time(
    models: dict[str, RobotModel], name: str, data: st.DataObject
) -> None:
    model = models[name]
    limits = _limits(model)
    n = model.joint_count
    dt_s = data.draw(st.floats(0.001, limits.max_dt_s))
    q = model.start_joint_positions_rad.copy()
    previous = np.zeros(n)
    # Get moving first, with arbitrary finite commands, so v0 is a real output of the limiter.
    for raw_values in data.draw(st.lists(st.lists(finite_value, min_size=n, max_size=n), max_size=40)):
        previous, _, _ = _run(model, limits, np.array(raw_values), previous, q, dt_s)
        q = q + previous * dt_s
    start_speed = float(np.max(np.abs(previous)))
    allowed_ticks = math.ceil(start_speed / limits.stop_deceleration_rad_s2 / dt_s) + 1
    raw = np.array(data.draw(raw_commands(n)))  # whatever the servo says, stopping wins
    for tick in range(allowed_ticks + 5):
        pose, jacobian = model.effector_pose_and_jacobian(q)
        result = limit_command(
            raw, previous, dt_s, q, jacobian, pose.position, True, limits, _jacobian_at(model)
        )
        assert result.non_finite == (not np.isfinite(raw).all())
        previous = result.joint_velocities_rad_s
        q = q + previous * dt_s
        if tick + 1 >= allowed_ticks:
            assert_array_equal(previous, np.zeros(n))


@pytest.mark.slow
@pytest.mark.parametrize("name", MODEL_NAMES)
@PROPERTY
@given(data=st.data())
def test_joints_never_pass_their_limits(
    models: dict[str, RobotModel], name: str, data: st.DataObject
) -> None:
    model = models[name]
    limits = _limits(model)
    n = model.joint_count
    q = model.start_joint_positions_rad.copy()
    limited = np.flatnonzero(np.isfinite(model.lower_limits_rad))
    for i in limited.tolist():  # start anywhere inside the limits, often close to one
        side = data.draw(st.sampled_from(["lower", "upper"]))
        gap = data.draw(st.floats(0.0, 0.3))
        q[i] = model.lower_limits_rad[i] + gap if side == "lower" else model.upper_limits_rad[i] - gap
    previous = np.zeros(n)
    # Commands held for a while (a servo pushing one way), at up to 10 times the caps.
    pushes = st.tuples(st.lists(st.floats(-5.0, 5.0), min_size=n, max_size=n), st.integers(1, 40), dt_value)
    for raw_values, ticks, dt_s in data.draw(st.lists(pushes, min_size=1, max_size=6)):
        h = clamped_dt_s(dt_s, limits.max_dt_s)
        for _ in range(ticks):
            previous, _, _ = _run(model, limits, np.array(raw_values), previous, q, dt_s)
            q = q + previous * h
            assert np.all(q[limited] >= model.lower_limits_rad[limited] - 1e-12)
            assert np.all(q[limited] <= model.upper_limits_rad[limited] + 1e-12)


@pytest.mark.parametrize("name", MODEL_NAMES)
@PROPERTY
@given(data=st.data())
def test_a_joint_inside_its_margin_only_slows_down_toward_its_limit(
    models: dict[str, RobotModel], name: str, data: st.DataObject
) -> None:
    model = models[name]
    limits = _limits(model)
    n = model.joint_count
    q = model.start_joint_positions_rad.copy()
    joint = data.draw(st.sampled_from(np.flatnonzero(np.isfinite(model.lower_limits_rad)).tolist()))
    q[joint] = model.upper_limits_rad[joint] - data.draw(st.floats(0.0, 0.09))
    previous = np.zeros(n)
    previous[joint] = data.draw(st.floats(0.0, float(limits.joint_speed_rad_s[joint])))
    raw = np.array(data.draw(st.lists(finite_value, min_size=n, max_size=n)))
    dt_s = data.draw(st.floats(0.0, limits.max_dt_s))
    out, reasons, _ = _run(model, limits, raw, previous, q, dt_s)
    assert f"joint_limit:{joint + 1}" in reasons or (previous[joint] == 0.0 and raw[joint] <= 0.0)
    assert out[joint] <= max(0.0, previous[joint] - limits.stop_deceleration_rad_s2 * dt_s) + 1e-12
