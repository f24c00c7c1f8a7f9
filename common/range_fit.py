"""Fitting the link to a user's own range of motion, as pure functions.

A range calibration (``bodylink range-calibrate``) records the body's poses while the user turns,
tilts and leans as far as is comfortable. From them:

- :func:`range_of_motion`: the extents about the neutral posture. The turn since neutral is the
  rotation vector ``phi = log(R_n^T R)`` in the body frame at neutral (X forward, Y left, Z up), so
  ``phi_z`` is the yaw (a turn, positive to the left), ``phi_y`` the pitch (a tilt, positive forward
  and down) and ``phi_x`` the roll (a sideways tilt, positive down on the right); each extent is
  the most negative and the most positive value seen. The lean is the displacement along the
  neutral forward axis, taken in the lean segments only, of the body's pivot: the point it turns
  about (a thorax's lower back, a head's neck), found from the turn, tilt and roll segments as the
  point of the body frame that stays put, ``(R_i - R_n) c = -(p_i - p_n)`` in least squares. A thorax
  tilting forward moves its marker forward too, but that motion comes with the tilt; the
  amplification swings the link about the same pivot (:func:`daemon.control.equations.
  amplified_body_pose`), so the tilt's own translation is never amplified as a lean.
- :func:`fit_gains`: the amplification, the bubble's zone and its rate. The task sphere (radius r,
  around the start point, a link's length L from the body) spans ``atan(r / L)`` of turn as seen
  from the body; lateral targets need it of yaw, vertical ones of pitch, so the rotation gain makes
  a ``fraction`` (default 80 %) of the smaller of the two extents cover it:
  ``k_r = atan(r / L) / (fraction * min(yaw, pitch))``. Depth needs r of lean:
  ``k_t = r / (fraction * lean)``. The bubble's zone is ``zone_fraction`` of the same extents (a
  small range, a small zone), and the rate makes the tip travel at ``top_speed_m_s`` when the user
  is at ``fraction`` of the range: the amplified excess there is
  ``k_r (fraction - zone_fraction) min(yaw, pitch) L``.

A symmetric extent is the smaller of the two directions (the sphere is symmetric about its centre).
Every angle is in radians, every length in metres.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from common.rotations import Mat3, Vec3, matrix_to_axis_angle

MAX_ROTATION_GAIN = 10.0
MAX_TRANSLATION_GAIN = 20.0
MIN_GAIN = 0.1
SEGMENTS = ("turn", "tilt", "roll", "lean")
"""What the user is asked to do in each part of the sweep (a segment's samples are labelled with it)."""
SWEEP: tuple[tuple[str, int, str], ...] = (
    ("turn", 1, "turn to the left"),
    ("turn", -1, "turn to the right"),
    ("tilt", 1, "tilt forward"),
    ("tilt", -1, "tilt back"),
    ("roll", 1, "tilt to the right"),
    ("roll", -1, "tilt to the left"),
    ("lean", 1, "lean forward, without turning or tilting"),
    ("lean", -1, "lean back, without turning or tilting"),
)
"""The sweep, in order: (segment, sign along the segment's axis, what the user is asked). Each
direction: move as far as is comfortable, hold, and come back to neutral."""


class RangeFitError(ValueError):
    """The recorded range cannot be fitted (no motion in a direction, a gain beyond its bound)."""


@dataclass(frozen=True, slots=True)
class RangeOfMotion:
    """How far the user moved about the neutral posture: (most negative, most positive) of each.

    Attributes:
        yaw_rad: the turn about the body's up axis (positive: to the left) [rad].
        pitch_rad: the tilt about the body's left axis (positive: forward, down) [rad].
        roll_rad: the tilt about the body's forward axis (positive: down on the right) [rad].
        lean_m: the pivot's displacement along the body's forward axis in the lean segments [m].
        pivot_in_body_m: the pivot in the body frame [m].
    """

    yaw_rad: tuple[float, float]
    pitch_rad: tuple[float, float]
    roll_rad: tuple[float, float]
    lean_m: tuple[float, float]
    pivot_in_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def extent(self, name: str) -> float:
        """The symmetric extent of ``yaw_rad``, ``pitch_rad``, ``roll_rad`` or ``lean_m``: the smaller
        of the two directions (0 when one of them was never reached)."""
        low, high = getattr(self, name)
        return max(0.0, min(-float(low), float(high)))


@dataclass(frozen=True, slots=True)
class FitSettings:
    """What the fit aims for.

    Attributes:
        link_length_m: the link's length at neutral, body to start point [m].
        sphere_radius_m: the task sphere's radius (``task.sphere_radius_m``) [m].
        fraction: the share of the range that covers the sphere (the rest is margin).
        zone_fraction: the share of the range inside the bubble's zone (below ``fraction``).
        top_speed_m_s: the tip's speed in bubble mode at ``fraction`` of the range [m/s].
    """

    link_length_m: float
    sphere_radius_m: float
    fraction: float = 0.8
    zone_fraction: float = 0.4
    top_speed_m_s: float = 0.15


@dataclass(frozen=True, slots=True)
class FittedGains:
    """The link's amplification and the bubble's settings for one user's range.

    Attributes:
        rotation_gain, translation_gain: ``control.amplification``.
        zone_rad, zone_m: ``control.bubble``'s zone [rad, m].
        rate_per_s: ``control.bubble.rate_per_s`` [1/s].
    """

    rotation_gain: float
    translation_gain: float
    zone_rad: float
    zone_m: float
    rate_per_s: float


def range_of_motion(
    rotation_neutral_in_world: Mat3,
    position_neutral_in_world: Vec3,
    samples: Iterable[tuple[str, Mat3, Vec3]],
) -> RangeOfMotion:
    """The extents of a sweep's body poses about the neutral pose.

    Args:
        rotation_neutral_in_world: R_n, the body's rotation in W at neutral.
        position_neutral_in_world: p_n, its position in W [m].
        samples: (segment, rotation in W, position in W [m]) of each pose recorded, the segment one
            of :data:`SEGMENTS`.

    Raises:
        RangeFitError: an unknown segment, or no sample at all.
    """
    turns, rows, offsets, lean_poses = [], [], [], []
    for segment, rotation, position in samples:
        if segment not in SEGMENTS:
            raise RangeFitError(f"segment {segment!r} is not one of {', '.join(SEGMENTS)}")
        turns.append(matrix_to_axis_angle(rotation_neutral_in_world.T @ rotation))
        if segment == "lean":
            lean_poses.append((rotation, position))
        else:  # the pivot c stays put: (R - R_n) c = -(p - p_n)
            rows.append(rotation - rotation_neutral_in_world)
            offsets.append(position_neutral_in_world - position)
    if not turns:
        raise RangeFitError("the sweep recorded no body pose")
    pivot = np.zeros(3)
    if rows:
        pivot = np.linalg.lstsq(np.vstack(rows), np.concatenate(offsets), rcond=None)[0]
    pivot_neutral = position_neutral_in_world + rotation_neutral_in_world @ pivot
    phi = np.array(turns)
    leans = [
        float((rotation_neutral_in_world.T @ (position + rotation @ pivot - pivot_neutral))[0])
        for rotation, position in lean_poses
    ]
    lean = np.array(leans) if leans else np.zeros(1)

    def span(values: np.ndarray) -> tuple[float, float]:
        return float(min(values.min(), 0.0)), float(max(values.max(), 0.0))

    pivot_in_body = (float(pivot[0]), float(pivot[1]), float(pivot[2]))
    return RangeOfMotion(span(phi[:, 2]), span(phi[:, 1]), span(phi[:, 0]), span(lean), pivot_in_body)


def mean_pose(rotations: Iterable[Mat3], positions: Iterable[Vec3]) -> tuple[Mat3, Vec3]:
    """The neutral pose of a still hold: the mean position and the rotation nearest the mean of the
    rotation matrices (its polar factor, by SVD) [m].

    Raises:
        RangeFitError: no pose.
    """
    rotation_list, position_list = list(rotations), list(positions)
    if not rotation_list:
        raise RangeFitError("the hold at neutral recorded no body pose")
    u, _, vt = np.linalg.svd(np.mean(rotation_list, axis=0))
    rotation = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return np.asarray(rotation, dtype=np.float64), np.asarray(
        np.mean(position_list, axis=0), dtype=np.float64
    )


def needed_turn_rad(sphere_radius_m: float, link_length_m: float) -> float:
    """The turn that moves the tip of a link of ``link_length_m`` by ``sphere_radius_m`` across it [rad]."""
    return math.atan2(sphere_radius_m, link_length_m)


def fit_gains(motion: RangeOfMotion, settings: FitSettings) -> FittedGains:
    """The amplification, the bubble's zone and its rate that make ``settings.fraction`` of the range
    cover the task sphere (the module's docstring gives the formulas).

    Raises:
        RangeFitError: settings out of their bounds, a direction never reached, or a gain beyond
            :data:`MAX_ROTATION_GAIN` / :data:`MAX_TRANSLATION_GAIN` (a range too small to be
            amplified safely: the user's noise would be amplified as much).
    """
    if not 0.0 < settings.zone_fraction < settings.fraction <= 1.0:
        raise RangeFitError(
            f"need 0 < zone_fraction ({settings.zone_fraction}) < fraction ({settings.fraction}) <= 1"
        )
    if settings.link_length_m <= 0.0 or settings.sphere_radius_m <= 0.0 or settings.top_speed_m_s <= 0.0:
        raise RangeFitError("link_length_m, sphere_radius_m and top_speed_m_s must be > 0")
    turn = min(motion.extent("yaw_rad"), motion.extent("pitch_rad"))
    lean = motion.extent("lean_m")
    if turn <= 0.0:
        raise RangeFitError(
            f"the sweep shows no turn both ways (yaw {motion.yaw_rad}, pitch {motion.pitch_rad})"
        )
    if lean <= 0.0:
        raise RangeFitError(f"the sweep shows no lean both ways (lean_m {motion.lean_m})")
    radius, length = settings.sphere_radius_m, settings.link_length_m
    rotation_gain = needed_turn_rad(radius, length) / (settings.fraction * turn)
    translation_gain = radius / (settings.fraction * lean)
    for name, gain, bound in (
        ("rotation_gain", rotation_gain, MAX_ROTATION_GAIN),
        ("translation_gain", translation_gain, MAX_TRANSLATION_GAIN),
    ):
        if not MIN_GAIN <= gain <= bound:
            raise RangeFitError(f"{name} {gain:.3f} is outside [{MIN_GAIN}, {bound}] for this range")
    excess_m = rotation_gain * (settings.fraction - settings.zone_fraction) * turn * length
    return FittedGains(
        rotation_gain=rotation_gain,
        translation_gain=translation_gain,
        zone_rad=settings.zone_fraction * turn,
        zone_m=settings.zone_fraction * lean,
        rate_per_s=settings.top_speed_m_s / excess_m,
    )
