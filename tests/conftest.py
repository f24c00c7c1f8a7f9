"""Shared fixtures: the two arm models (built once: parsing a URDF is the slow part) and their servo caps;
and the ``slow`` mark of the test files whose owners have not marked them yet (see ``SLOW_ELSEWHERE``)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from daemon.config.models import ControlConfig
from daemon.control.resolved_rate import ServoLimits
from daemon.control.robot_model import RobotModel

# Slow tests in files that carry no ``slow`` mark of their own yet (each file's owner moves it into the
# file, as ``pytestmark`` or a decorator, and deletes its line here). Node-id prefixes.
SLOW_ELSEWHERE = (
    "test_clock_loop.py",  # real-clock loop runs
    "test_loop_wake.py",  # real-clock wake-ups
    "test_pipeline_step.py",  # 10 s simulated trials, four arms and modes
    "test_safety_properties.py",  # hypothesis over whole pipeline runs
    "test_simulated_operator.py",  # simulated trials, seed against seed
    "test_failure_modes_inputs.py",  # simulated loop runs, Zenoh and UDP rigs
    "test_failure_modes_body_truth.py",  # simulated loop runs, Zenoh and UDP rigs, hypothesis
    "test_memory_bounds.py",  # a long loopback run
    "test_input_guard.py::test_body_guard_invariants",  # hypothesis
    "test_input_guard.py::test_joystick_guard_invariants",  # hypothesis
    "test_input_guard.py::test_body_guard_never_raises_on_any_time_or_shape",  # hypothesis
    "test_output_limiter.py::test_joints_never_pass_their_limits",  # hypothesis over runs
    "test_output_limiter.py::test_every_output_holds_the_caps_and_the_rate_limit",  # hypothesis
    "test_output_limiter.py::test_a_stop_reaches_exactly_zero_in_time",  # hypothesis over stops
    "test_joystick_mapping.py::test_speed_per_axis_never_exceeds_the_gain",  # hypothesis
    "test_fake_robot.py::test_results_do_not_depend_on_polling",  # long simulated runs
    "test_fake_robot.py::test_the_quick_path_is_the_exact_one_bit_for_bit",  # hypothesis over runs
    "test_fake_robot.py::test_joint_limits_hold",  # hypothesis over runs
    "test_fake_robot.py::test_no_lag_no_latency_integrates_exactly",  # hypothesis over runs
    "test_fake_robot.py::test_first_order_lag_matches_a_fine_euler_integration",  # hypothesis
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.removeprefix("tests/").startswith(SLOW_ELSEWHERE):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def gen3() -> RobotModel:
    return RobotModel("gen3")


@pytest.fixture(scope="session")
def jaco2() -> RobotModel:
    return RobotModel("jaco2")


@pytest.fixture(scope="session")
def models(gen3: RobotModel, jaco2: RobotModel) -> dict[str, RobotModel]:
    return {"gen3": gen3, "jaco2": jaco2}


def _servo_limits(model: RobotModel, control: ControlConfig | None = None) -> ServoLimits:
    control = control or ControlConfig()
    return ServoLimits(
        joint_speed_rad_s=np.minimum(model.velocity_limits_rad_s, control.joint_speed_limit_rad_s),
        linear_speed_m_s=control.cartesian_speed_limit_m_s,
        angular_speed_rad_s=control.angular_speed_limit_rad_s,
        lower_limits_rad=model.lower_limits_rad,
        upper_limits_rad=model.upper_limits_rad,
        joint_limit_margin_rad=control.joint_limit_margin_rad,
    )


@pytest.fixture(scope="session")
def servo_limits() -> Callable[..., ServoLimits]:
    """``servo_limits(model, control=None)``: the caps the pipeline applies (default control config)."""
    return _servo_limits
