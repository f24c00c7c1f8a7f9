"""Shared fixtures: the two arm models (built once: parsing a URDF is the slow part) and their servo caps."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from daemon.config.models import ControlConfig
from daemon.control.resolved_rate import ServoLimits
from daemon.control.robot_model import RobotModel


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
