"""The first message of every recording (``bodylink/run``): what the run was made of.

The effective configuration (as ``bodylink check-config`` prints it), the calibration in use (every
``*_in_world`` transform of the input sources), the robot model (name, URDF digest, joints, limits,
start pose), the task as it started (``Task.describe()``, which a replay rebuilds), and the versions
of bodylink and of the libraries that compute a tick.
"""

from __future__ import annotations

import hashlib
import importlib
import platform
from importlib import metadata, resources
from typing import Any

from daemon.config.models import Config
from daemon.control.robot_model import RobotModel
from daemon.record.channels import RunMessage, numbers

_LIBRARIES = ("bodylink", "numpy", "pin", "pydantic", "eclipse-zenoh", "mcap")


def software_versions() -> dict[str, str]:
    """Python's version and each library's installed one (``not installed`` if absent)."""
    versions = {"python": platform.python_version()}
    for name in _LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def machine() -> dict[str, str]:
    """What the floating-point results may depend on beside the software: the processor and the
    SIMD features numpy dispatches to (its vectorised functions may differ in the last bit from
    one instruction set to another), and the BLAS numpy uses."""
    model = platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:  # numpy's private table of the features it found (no public one gives them)
        features = importlib.import_module("numpy._core._multiarray_umath").__cpu_features__
        simd = ",".join(sorted(name for name, present in features.items() if present))
    except (ImportError, AttributeError):  # another numpy layout: unknown
        simd = "unknown"
    return {"cpu": model, "arch": platform.machine(), "numpy_simd": simd}


def calibration(config: Config) -> dict[str, Any]:
    """Every frame registration in use: ``<slot>.<key>`` for each ``*_in_world`` key of the input
    sources, and ``robot.base_pose_in_world`` (the files behind them are in the effective config's
    ``calibrations``)."""
    found: dict[str, Any] = {}
    inputs = config.inputs.model_dump(mode="json")
    for slot in ("body", "joystick", "joystick_mapping"):
        for key, value in (inputs.get(slot) or {}).items():
            if key.endswith("_in_world"):
                found[f"{slot}.{key}"] = value
    found["robot.base_pose_in_world"] = config.robot.base_pose_in_world.model_dump(mode="json")
    return found


def robot_model(model: RobotModel, start_joint_positions_rad: Any) -> dict[str, Any]:
    """The arm's model as the servo used it (the URDF's SHA-256 names the exact file)."""
    urdf = resources.files("daemon.control").joinpath("models", model.spec.urdf).read_bytes()
    return {
        "name": model.name,
        "urdf": model.spec.urdf,
        "urdf_sha256": hashlib.sha256(urdf).hexdigest(),
        "effector_frame": model.spec.effector_frame,
        "joint_count": model.joint_count,
        "lower_limits_rad": numbers(model.lower_limits_rad),
        "upper_limits_rad": numbers(model.upper_limits_rad),
        "velocity_limits_rad_s": numbers(model.velocity_limits_rad_s),
        "start_joint_positions_rad": numbers(start_joint_positions_rad),
    }


def run_message(
    config: Config,
    model: RobotModel,
    start_joint_positions_rad: Any,
    task: dict[str, Any],
    t_s: float,
    realtime: bool,
) -> RunMessage:
    """The ``bodylink/run`` message of a run starting at daemon time ``t_s`` [s]."""
    return RunMessage(
        t=t_s,
        clock="real" if realtime else "sim",
        software=software_versions(),
        machine=machine(),
        config=config.model_dump(mode="json"),
        calibration=calibration(config),
        robot_model=robot_model(model, start_joint_positions_rad),
        task=task,
    )
