"""The calibration file: one registered transform, the points it came from and how well they fit.

``bodylink calibrate`` writes it; a config is to reference it (see the README's "Frame registration").
Every frame registered is a child frame's pose in the world W: ``motive_in_world`` (Motive's Z-up
frame O), ``headset_world_in_world`` (the headset's world W_AR), ``base_in_world`` (the robot base
B_R). A file is refused, with a message naming the file, the key, the value and what is allowed
(as the config loader words it), when it is malformed, when its residuals do not follow from its
transform and points (a hand-edited transform), or when its RMS exceeds its own threshold: a
calibration that was refused must never be applied.
"""

from __future__ import annotations

import json
import math
import os
from datetime import datetime
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import AwareDatetime, Field, ValidationError, model_validator

from common.arrays import FloatArray
from common.config_base import StrictModel, TransformConfig
from common.registration import RigidRegistration
from common.rotations import quat_to_matrix
from daemon.config.strict_yaml import ConfigError, read_yaml

TransformName = Literal["motive_in_world", "headset_world_in_world", "base_in_world"]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Point = tuple[FiniteFloat, FiniteFloat, FiniteFloat]

RESIDUAL_CHECK_TOLERANCE_M = 1e-6
"""A stored residual may differ from the one its transform and points give by this much [m]: far
above the round trip of a float through YAML (exact) and far below any residual worth reporting."""


class CalibrationPoint(StrictModel):
    """One pair of corresponding points and its residual after the fit."""

    in_child_m: Point = Field(description="the point in the registered (child) frame [m]")
    in_world_m: Point = Field(description="the same point in W [m]")
    residual_m: float = Field(ge=0.0, description="|transform(in_child_m) - in_world_m| [m]")


class CalibrationFile(StrictModel):
    """A registration of one frame in W, as ``bodylink calibrate`` found it."""

    transform_name: TransformName = Field(description="which frame's pose in W this is")
    date: AwareDatetime = Field(description="when the points were collected (ISO 8601, with a UTC offset)")
    backend: Literal["loopback", "lab"] = Field(
        description="loopback: a rehearsal on the fake arm and fake Motive, never a lab's registration"
    )
    procedure: str = Field(max_length=500, description="how the points were collected, for a person")
    transform: TransformConfig = Field(description="the child frame's pose in W")
    points: tuple[CalibrationPoint, ...] = Field(min_length=3, description="the points used, in order")
    rms_m: float = Field(ge=0.0, description="root mean square of the residuals [m]")
    worst_m: float = Field(ge=0.0, description="the largest residual [m]")
    max_rms_m: float = Field(gt=0.0, le=0.1, description="the RMS threshold the fit was held to [m]")

    @model_validator(mode="after")
    def _residuals_follow_from_the_transform(self) -> CalibrationFile:
        rotation = quat_to_matrix(self.transform.quat_xyzw)
        position = np.array(self.transform.position_m)
        residuals = [
            float(
                np.linalg.norm(rotation @ np.array(point.in_child_m) + position - np.array(point.in_world_m))
            )
            for point in self.points
        ]
        for index, (stored, computed) in enumerate(zip(self.points, residuals, strict=True)):
            if abs(stored.residual_m - computed) > RESIDUAL_CHECK_TOLERANCE_M:
                raise ValueError(
                    f"points.{index}.residual_m {stored.residual_m!r} is not what transform gives for this "
                    f"point ({computed:.9f}): the transform or the points were edited"
                )
        rms = math.sqrt(sum(r * r for r in residuals) / len(residuals))
        if abs(self.rms_m - rms) > RESIDUAL_CHECK_TOLERANCE_M:
            raise ValueError(f"rms_m {self.rms_m!r} is not the RMS of the residuals ({rms:.9f})")
        if abs(self.worst_m - max(residuals)) > RESIDUAL_CHECK_TOLERANCE_M:
            raise ValueError(f"worst_m {self.worst_m!r} is not the largest residual ({max(residuals):.9f})")
        if self.rms_m > self.max_rms_m:
            raise ValueError(
                f"rms_m {self.rms_m!r} exceeds max_rms_m {self.max_rms_m!r}: "
                "a refused calibration is never used"
            )
        return self


class AppliedCalibration(CalibrationFile):
    """A calibration file as a config applied it: its content and the path the config named."""

    file: str = Field(min_length=1, description="the file, as the config named it (relative to the config)")


def calibration_from_registration(
    transform_name: TransformName,
    registration: RigidRegistration,
    points_in_child_m: FloatArray,
    points_in_world_m: FloatArray,
    *,
    max_rms_m: float,
    backend: Literal["loopback", "lab"],
    procedure: str,
    date: datetime,
) -> CalibrationFile:
    """The file of a registration (``common.registration.register_points``) and the points it used."""
    points = tuple(
        CalibrationPoint(
            in_child_m=(float(child[0]), float(child[1]), float(child[2])),
            in_world_m=(float(world[0]), float(world[1]), float(world[2])),
            residual_m=float(residual),
        )
        for child, world, residual in zip(
            points_in_child_m, points_in_world_m, registration.residuals_m, strict=True
        )
    )
    position = registration.position_m
    quat = registration.quat_xyzw
    return CalibrationFile(
        transform_name=transform_name,
        date=date,
        backend=backend,
        procedure=procedure,
        transform=TransformConfig(
            position_m=(float(position[0]), float(position[1]), float(position[2])),
            quat_xyzw=(float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])),
        ),
        points=points,
        rms_m=registration.rms_m,
        worst_m=registration.worst_m,
        max_rms_m=max_rms_m,
    )


def _describe(error: Any) -> str:
    """One problem as the config loader words it: ``key = value: message (allowed ...)``."""
    key = ".".join(str(part) for part in error["loc"]) or "(top level)"
    value = error.get("input")
    message = str(error["msg"]).replace("Input should be", "must be").replace("Value error, ", "")
    if error["type"] == "extra_forbidden":
        section = str(error["loc"][0]) if len(error["loc"]) > 1 else ""
        models: dict[str, type[StrictModel]] = {"transform": TransformConfig, "points": CalibrationPoint}
        model = models.get(section, CalibrationFile)
        allowed = ", ".join(sorted(model.model_fields))
        return f"{key}: unknown key (value {value!r}); allowed here: {allowed}"
    if error["type"] == "missing":
        return f"{key}: missing; {message}"
    if isinstance(value, dict):
        return f"{key}: {message}"
    return f"{key} = {value!r}: {message}"


def parse_calibration(data: Any, source: str = "<calibration>") -> CalibrationFile:
    """Validate an already-parsed mapping (strict JSON rules, as the config); raise :class:`ConfigError`."""
    if not isinstance(data, dict):
        raise ConfigError(source, [f"(top level) = {data!r}: must be a mapping of keys"])
    try:
        return CalibrationFile.model_validate_json(json.dumps(data, default=str), strict=True)
    except ValidationError as error:
        raise ConfigError(source, [_describe(e) for e in error.errors()]) from None


def load_calibration(path: str | Path) -> CalibrationFile:
    """Read and validate a calibration file (YAML, duplicate keys refused; JSON is YAML too)."""
    return parse_calibration(read_yaml(path), str(path))


# Where a config may name a calibration file instead of typing the transform: the key path, the
# transform it must hold, and the backends it may serve.
CALIBRATED_KEYS: tuple[tuple[tuple[str, ...], TransformName], ...] = (
    (("inputs", "body", "motive_in_world"), "motive_in_world"),
    (("inputs", "body", "headset_world_in_world"), "headset_world_in_world"),
    (("robot", "base_pose_in_world"), "base_in_world"),
)


def expand_calibrations(data: Any, folder: Path, source: str) -> Any:
    """A raw config with every ``{calibration: FILE}`` registration replaced by that file's transform,
    and the file itself under ``calibrations.<key>`` (an :class:`AppliedCalibration`: every recording
    stores the effective config, so it keeps the date, the points and the residuals behind each
    registration it ran with).

    ``FILE`` is relative to the config's ``folder``. Refused, naming the key, the file and why: a file
    that does not load (``load_calibration``'s own errors), one that registers another frame, and a
    loopback rehearsal's file in a config that drives a real arm (``robot.adapter.kind`` not
    ``fake``). Anything else is left as it is, for the config's own validation.
    """
    if not isinstance(data, dict):
        return data
    problems: list[str] = []
    for path, transform_name in CALIBRATED_KEYS:
        parent: Any = data
        for part in path[:-1]:
            parent = parent.get(part) if isinstance(parent, dict) else None
        value = parent.get(path[-1]) if isinstance(parent, dict) else None
        if not (isinstance(value, dict) and "calibration" in value):
            continue
        key, file = ".".join(path), value["calibration"]
        if len(value) > 1:
            others = ", ".join(sorted(str(name) for name in value if name != "calibration"))
            problems.append(
                f"{key}.calibration = {file!r}: the file holds the whole transform; give it alone, "
                f"without {others}"
            )
            continue
        if not isinstance(file, str) or not file:
            problems.append(f"{key}.calibration = {file!r}: must be the path of a calibration file")
            continue
        file_path = Path(file) if Path(file).is_absolute() else folder / file
        try:
            calibration = load_calibration(file_path)
        except ConfigError as error:
            problems.extend(f"{key}.calibration = {file!r}: {line}" for line in str(error).splitlines())
            continue
        if calibration.transform_name != transform_name:
            problems.append(
                f"{key}.calibration = {file!r}: the file registers {calibration.transform_name}, "
                f"this key needs {transform_name}"
            )
            continue
        robot = data.get("robot")
        adapter = robot.get("adapter") if isinstance(robot, dict) else None
        robot_kind = adapter.get("kind", "fake") if isinstance(adapter, dict) else "fake"
        if calibration.backend == "loopback" and robot_kind != "fake":
            problems.append(
                f"{key}.calibration = {file!r}: a loopback rehearsal's calibration (backend loopback) "
                f"never serves a real arm (robot.adapter.kind {robot_kind!r})"
            )
            continue
        parent[path[-1]] = calibration.transform.model_dump(mode="json")
        applied = data.setdefault("calibrations", {})
        if isinstance(applied, dict):  # else: the config's own validation names the bad value
            applied[key] = {**calibration.model_dump(mode="json"), "file": file}
    if problems:
        raise ConfigError(source, problems)
    return data


def save_calibration(calibration: CalibrationFile, path: str | Path) -> None:
    """Write ``calibration`` as YAML (a temporary file, then a rename: never half a file)."""
    target = Path(path)
    header = (
        f"# bodylink calibration: {calibration.transform_name}, the pose of that frame in W.\n"
        "# Written by `bodylink calibrate`; editing the transform or the points makes it invalid.\n"
    )
    body = yaml.safe_dump(calibration.model_dump(mode="json"), sort_keys=False)
    temporary = target.with_name(f".{target.name}.tmp")
    temporary.write_text(header + body, encoding="utf-8")
    os.replace(temporary, target)
