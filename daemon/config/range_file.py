"""The range-of-motion file: one participant's range calibration and the gains fitted to it.

``bodylink range-calibrate`` writes it (``participants/<id>/range.yaml``); a config names it as
``control.range_fit: FILE`` (relative to the config), and the loader (:func:`expand_range_fit`) then
sets ``control.amplification`` and the bubble's ``zone_deg``, ``zone_m`` and ``rate_per_s`` from it
and keeps the file's content under ``control.range_fit`` (an :class:`AppliedRangeFit`): every
recording stores the effective config, so it keeps the range and the fit it ran with. A file is
refused, naming the file and the key, when it is malformed or when its derived gains do not follow
from its range and settings (a hand-edited gain).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import AwareDatetime, Field, ValidationError, model_validator

from common.config_base import StrictModel
from common.range_fit import FitSettings, RangeFitError, RangeOfMotion, fit_gains
from daemon.config.strict_yaml import ConfigError, read_yaml

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Extent = tuple[FiniteFloat, FiniteFloat]
DERIVED_TOLERANCE = 1e-9
"""A stored gain may differ from the one its range and settings give by this much (relative): far
above a float's round trip through YAML (exact), far below any change worth making by hand."""


class RangeExtents(StrictModel):
    """The extents about the neutral posture, (most negative, most positive) of each."""

    yaw_rad: Extent = Field(description="turn about the body's up axis, positive to the left [rad]")
    pitch_rad: Extent = Field(description="tilt about the body's left axis, positive forward [rad]")
    roll_rad: Extent = Field(
        description="tilt about the body's forward axis, positive down on the right [rad]"
    )
    lean_m: Extent = Field(
        description="the pivot's displacement along the body's forward axis while leaning [m]"
    )
    pivot_in_body_m: tuple[FiniteFloat, FiniteFloat, FiniteFloat] = Field(
        description="the point the body turned about, in the body frame [m]"
    )

    def motion(self) -> RangeOfMotion:
        return RangeOfMotion(self.yaw_rad, self.pitch_rad, self.roll_rad, self.lean_m, self.pivot_in_body_m)


class RangeFitSettings(StrictModel):
    """What the fit aimed for (:class:`common.range_fit.FitSettings`)."""

    link_length_m: float = Field(gt=0.0, le=3.0, description="the link's length at neutral [m]")
    sphere_radius_m: float = Field(gt=0.0, le=0.5, description="the task sphere's radius [m]")
    fraction: float = Field(gt=0.0, le=1.0, description="share of the range that covers the sphere")
    zone_fraction: float = Field(gt=0.0, lt=1.0, description="share of the range inside the bubble's zone")
    top_speed_m_s: float = Field(gt=0.0, le=0.5, description="bubble: the tip's speed at `fraction` [m/s]")


class RangeDerived(StrictModel):
    """The gains the fit set (what the config takes)."""

    rotation_gain: float = Field(description="control.amplification.rotation_gain")
    translation_gain: float = Field(description="control.amplification.translation_gain")
    pivot_in_body_m: tuple[float, float, float] = Field(description="control.amplification.pivot_in_body_m")
    bubble_zone_deg: float = Field(description="control.bubble.zone_deg [deg]")
    bubble_zone_m: float = Field(description="control.bubble.zone_m [m]")
    bubble_rate_per_s: float = Field(description="control.bubble.rate_per_s [1/s]")


class RangeFitFile(StrictModel):
    """One participant's range of motion, as ``bodylink range-calibrate`` recorded it, and the fit."""

    participant: str = Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$", description="the participant's id")
    date: AwareDatetime = Field(description="when the sweep was recorded (ISO 8601, with a UTC offset)")
    backend: Literal["loopback", "lab"] = Field(
        description="loopback: the simulated participant's sweep, never a person's range"
    )
    procedure: str = Field(max_length=500, description="how the sweep was done, for a person")
    seconds_per_direction: float = Field(gt=0.0, le=60.0, description="time given to each direction [s]")
    samples: int = Field(ge=1, description="body poses recorded")
    range: RangeExtents
    fit: RangeFitSettings
    derived: RangeDerived

    @model_validator(mode="after")
    def _derived_follows_from_the_range(self) -> RangeFitFile:
        settings = FitSettings(**self.fit.model_dump())
        try:
            gains = fit_gains(self.range.motion(), settings)
        except RangeFitError as error:
            raise ValueError(f"range and fit give no gains: {error}") from None
        expected = derived_of(
            gains.rotation_gain,
            gains.translation_gain,
            self.range.pivot_in_body_m,
            gains.zone_rad,
            gains.zone_m,
            gains.rate_per_s,
        )
        for name, value in expected.model_dump().items():
            stored = getattr(self.derived, name)
            if not all(
                math.isclose(a, b, rel_tol=DERIVED_TOLERANCE, abs_tol=0.0)
                for a, b in zip(np.atleast_1d(stored), np.atleast_1d(value), strict=True)
            ):
                raise ValueError(
                    f"derived.{name} {stored!r} is not what range and fit give ({value!r}): "
                    "the file was edited"
                )
        return self


class AppliedRangeFit(RangeFitFile):
    """A range file as a config applied it: its content and the path the config named."""

    file: str = Field(min_length=1, description="the file, as the config named it (relative to the config)")


def derived_of(
    rotation_gain: float,
    translation_gain: float,
    pivot_in_body_m: tuple[float, float, float],
    zone_rad: float,
    zone_m: float,
    rate_per_s: float,
) -> RangeDerived:
    """The file's ``derived`` section of fitted gains (the zone in degrees, as the config takes it)."""
    return RangeDerived(
        rotation_gain=rotation_gain,
        translation_gain=translation_gain,
        pivot_in_body_m=pivot_in_body_m,
        bubble_zone_deg=math.degrees(zone_rad),
        bubble_zone_m=zone_m,
        bubble_rate_per_s=rate_per_s,
    )


def _describe(error: Any) -> str:
    key = ".".join(str(part) for part in error["loc"]) or "(top level)"
    message = str(error["msg"]).replace("Input should be", "must be").replace("Value error, ", "")
    if error["type"] == "extra_forbidden":
        return f"{key}: unknown key (value {error.get('input')!r})"
    if error["type"] == "missing":
        return f"{key}: missing; {message}"
    value = error.get("input")
    return f"{key}: {message}" if isinstance(value, dict) else f"{key} = {value!r}: {message}"


def parse_range_fit(data: Any, source: str = "<range>") -> RangeFitFile:
    """Validate an already-parsed mapping (strict JSON rules, as the config); raise :class:`ConfigError`."""
    if not isinstance(data, dict):
        raise ConfigError(source, [f"(top level) = {data!r}: must be a mapping of keys"])
    try:
        return RangeFitFile.model_validate_json(json.dumps(data, default=str), strict=True)
    except ValidationError as error:
        raise ConfigError(source, [_describe(e) for e in error.errors()]) from None


def load_range_fit(path: str | Path) -> RangeFitFile:
    """Read and validate a range file (YAML, duplicate keys refused)."""
    return parse_range_fit(read_yaml(path), str(path))


def save_range_fit(range_fit: RangeFitFile, path: str | Path) -> None:
    """Write ``range_fit`` as YAML, its folder made if needed (a temporary file, then a rename)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    header = (
        f"# bodylink range of motion: participant {range_fit.participant}, and the gains fitted to it.\n"
        "# Written by `bodylink range-calibrate`; editing the range or the gains makes it invalid.\n"
    )
    body = yaml.safe_dump(range_fit.model_dump(mode="json"), sort_keys=False)
    temporary = target.with_name(f".{target.name}.tmp")
    temporary.write_text(header + body, encoding="utf-8")
    os.replace(temporary, target)


FITTED_BUBBLE_KEYS = ("zone_deg", "zone_m", "rate_per_s")


def expand_range_fit(data: Any, folder: Path, source: str) -> Any:
    """A raw config with ``control.range_fit: FILE`` applied: ``control.amplification`` and the bubble's
    fitted keys set from the file, and the file's content (with ``file``) at ``control.range_fit``.

    ``FILE`` is relative to the config's ``folder``. Refused, naming the key and the file: a file that
    does not load, gains typed beside it (``control.amplification``, ``control.bubble.zone_deg`` ...:
    the file sets them), and a loopback file (the simulated participant's) in a config that drives a
    real arm. Anything else is left for the config's own validation.
    """
    control = data.get("control") if isinstance(data, dict) else None
    if not isinstance(control, dict) or not isinstance(control.get("range_fit"), str):
        return data
    file = control["range_fit"]
    key = "control.range_fit"
    problems: list[str] = []
    file_path = Path(file) if Path(file).is_absolute() else folder / file
    range_fit: RangeFitFile | None = None
    try:
        range_fit = load_range_fit(file_path)
    except ConfigError as error:
        problems.extend(f"{key} = {file!r}: {line}" for line in str(error).splitlines())
    bubble = control.get("bubble")
    typed = (["control.amplification"] if "amplification" in control else []) + [
        f"control.bubble.{name}" for name in FITTED_BUBBLE_KEYS if isinstance(bubble, dict) and name in bubble
    ]
    if typed:
        problems.append(f"{key} = {file!r}: the file sets {', '.join(typed)}; give them in one place")
    robot = data.get("robot")
    adapter = robot.get("adapter") if isinstance(robot, dict) else None
    robot_kind = adapter.get("kind", "fake") if isinstance(adapter, dict) else "fake"
    if range_fit is not None and range_fit.backend == "loopback" and robot_kind != "fake":
        problems.append(
            f"{key} = {file!r}: a simulated participant's range (backend loopback) never serves a real "
            f"arm (robot.adapter.kind {robot_kind!r})"
        )
    if problems or range_fit is None:
        raise ConfigError(source, problems)
    derived = range_fit.derived
    control["amplification"] = {
        "rotation_gain": derived.rotation_gain,
        "translation_gain": derived.translation_gain,
        "pivot_in_body_m": list(derived.pivot_in_body_m),
    }
    fitted_bubble = {
        "zone_deg": derived.bubble_zone_deg,
        "zone_m": derived.bubble_zone_m,
        "rate_per_s": derived.bubble_rate_per_s,
    }
    control["bubble"] = {**(bubble if isinstance(bubble, dict) else {}), **fitted_bubble}
    control["range_fit"] = {**range_fit.model_dump(mode="json"), "file": file}
    return data
