"""The range fit's pure functions: the extents of a sweep and the gains fitted to them, by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.range_fit import (
    FitSettings,
    RangeFitError,
    RangeOfMotion,
    fit_gains,
    mean_pose,
    range_of_motion,
)
from common.rotations import axis_angle_to_matrix

FACING = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi]))  # neutral: the body faces -x
NEUTRAL_AT = np.array([1.0, 0.0, 1.2])


def _sample(
    segment: str, turn: tuple[float, float, float], offset: tuple[float, float, float] = (0, 0, 0)
) -> tuple[str, np.ndarray, np.ndarray]:
    """A pose turned by ``turn`` (roll, pitch, yaw in the body frame at neutral), moved by ``offset`` in W."""
    return segment, FACING @ axis_angle_to_matrix(np.array(turn)), NEUTRAL_AT + np.array(offset)


def test_the_extents_are_the_turn_in_the_neutral_body_frame_and_the_lean_along_its_forward_axis() -> None:
    samples = [
        _sample("turn", (0.0, 0.0, 0.10)),  # to the left
        _sample("turn", (0.0, 0.0, -0.05)),
        _sample("tilt", (0.0, 0.07, 0.0), (-0.02, 0.0, 0.0)),  # forward: the marker moves too
        _sample("tilt", (0.0, -0.04, 0.0)),
        _sample("roll", (0.03, 0.0, 0.0)),
        _sample("lean", (0.0, 0.0, 0.0), (-0.025, 0.0, 0.0)),  # forward is -x in W
        _sample("lean", (0.0, 0.0, 0.0), (0.01, 0.003, 0.0)),
    ]
    motion = range_of_motion(FACING, NEUTRAL_AT, samples)
    assert motion.yaw_rad == pytest.approx((-0.05, 0.10))
    assert motion.pitch_rad == pytest.approx((-0.04, 0.07))
    assert motion.roll_rad == pytest.approx((0.0, 0.03))
    assert motion.lean_m == pytest.approx((-0.01, 0.025)), "the tilt's own marker motion is not a lean"
    assert motion.extent("yaw_rad") == pytest.approx(0.05) and motion.extent("roll_rad") == 0.0


def test_the_gains_by_hand() -> None:
    """Yaw 0.10 and pitch 0.08 each way: the sphere (0.15 m at 1 m, atan(0.15) = 0.148890 rad) on 80 %
    of the smaller, 0.064 rad: k_r = 2.326405; 0.15 m on 80 % of a 2 cm lean: k_t = 9.375; the zone
    40 % of 0.08 rad and of 2 cm; the rate: 0.15 m/s over k_r (0.8 - 0.4) 0.08 rad 1 m = 0.074445 m."""
    motion = RangeOfMotion((-0.10, 0.12), (-0.09, 0.08), (-0.05, 0.05), (-0.03, 0.02))
    gains = fit_gains(motion, FitSettings(link_length_m=1.0, sphere_radius_m=0.15))
    assert gains.rotation_gain == pytest.approx(0.148889947609497 / 0.064, rel=1e-12)
    assert gains.rotation_gain == pytest.approx(2.326405, rel=1e-6)
    assert gains.translation_gain == pytest.approx(9.375, rel=1e-12)
    assert gains.zone_rad == pytest.approx(0.032, rel=1e-12) and gains.zone_m == pytest.approx(
        0.008, rel=1e-12
    )
    assert gains.rate_per_s == pytest.approx(0.15 / (2.326405 * 0.032), rel=1e-6)
    assert gains.rate_per_s == pytest.approx(2.014911, rel=1e-6)


def test_a_large_range_gets_a_gain_below_one_and_a_small_one_above() -> None:
    settings = FitSettings(link_length_m=1.0, sphere_radius_m=0.15)
    large = fit_gains(RangeOfMotion((-0.8, 0.8), (-0.5, 0.5), (-0.4, 0.4), (-0.25, 0.25)), settings)
    small = fit_gains(RangeOfMotion((-0.12, 0.12), (-0.08, 0.08), (-0.06, 0.06), (-0.02, 0.02)), settings)
    assert large.rotation_gain < 1.0 < small.rotation_gain
    assert large.translation_gain < 1.0 < small.translation_gain
    assert small.zone_rad < large.zone_rad, "a small range, a small zone"


@pytest.mark.parametrize(
    ("motion", "words"),
    [
        (RangeOfMotion((0.0, 0.1), (-0.1, 0.1), (0.0, 0.0), (-0.02, 0.02)), "no turn both ways"),
        (RangeOfMotion((-0.1, 0.1), (-0.1, 0.1), (0.0, 0.0), (0.0, 0.02)), "no lean both ways"),
        (RangeOfMotion((-0.01, 0.01), (-0.01, 0.01), (0.0, 0.0), (-0.02, 0.02)), "rotation_gain"),
    ],
)
def test_a_range_that_cannot_be_fitted_is_refused(motion: RangeOfMotion, words: str) -> None:
    with pytest.raises(RangeFitError, match=words):
        fit_gains(motion, FitSettings(link_length_m=1.0, sphere_radius_m=0.15))


def test_the_zone_must_lie_inside_the_fraction() -> None:
    motion = RangeOfMotion((-0.1, 0.1), (-0.1, 0.1), (0.0, 0.0), (-0.02, 0.02))
    with pytest.raises(RangeFitError, match="zone_fraction"):
        fit_gains(
            motion, FitSettings(link_length_m=1.0, sphere_radius_m=0.15, fraction=0.5, zone_fraction=0.5)
        )


def test_the_neutral_pose_is_the_mean_of_the_hold() -> None:
    rotations = [FACING @ axis_angle_to_matrix(np.array([0.0, 0.0, turn])) for turn in (-0.01, 0.01)]
    rotation, position = mean_pose(rotations, [NEUTRAL_AT + 0.001, NEUTRAL_AT - 0.001])
    np.testing.assert_allclose(rotation, FACING, atol=1e-12)
    np.testing.assert_allclose(position, NEUTRAL_AT, atol=1e-15)
    assert math.isclose(np.linalg.det(rotation), 1.0)
    with pytest.raises(RangeFitError, match="neutral"):
        mean_pose([], [])
