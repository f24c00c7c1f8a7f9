"""daemon.task: the paper's targets (Fibonacci sphere, center/sphere alternation) and the dwell rule."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from daemon.task.targets import fibonacci_sphere, trial_targets
from daemon.task.trial import Trial

CENTER = np.array([0.45, 0.0, 0.43])
RADIUS_M = 0.15
TICK_S = 0.005


def _angles_deg(points: np.ndarray) -> np.ndarray:
    cosines = np.clip(points @ points.T, -1.0, 1.0)
    angles = np.degrees(np.arccos(cosines))
    np.fill_diagonal(angles, np.inf)
    return np.asarray(angles, dtype=np.float64)


# Targets -------------------------------------------------------------------------------------------
def test_fifteen_points_on_the_sphere_around_the_center() -> None:
    targets = trial_targets(CENTER, RADIUS_M, 15)
    sphere = targets[0::2]
    assert sphere.shape == (15, 3)
    assert_allclose(np.linalg.norm(sphere - CENTER, axis=1), RADIUS_M, atol=1e-12)
    assert len({tuple(np.round(p, 9)) for p in sphere}) == 15


def test_fibonacci_points_are_nearly_uniform() -> None:
    """For 15 points the best packing keeps neighbours about 53 deg apart; the lattice is close, the
    points balance around the center, and no direction of the sphere is far from a target."""
    points = fibonacci_sphere(15)
    assert_allclose(np.linalg.norm(points, axis=1), 1.0, atol=1e-12)
    nearest = _angles_deg(points).min(axis=1)
    assert nearest.min() > 45.0
    assert nearest.max() / nearest.min() < 1.2
    assert np.linalg.norm(points.mean(axis=0)) < 0.05
    # Covering radius, sampled: every direction within 45 deg of a target.
    directions = np.random.default_rng(0).normal(size=(5000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip((directions @ points.T).max(axis=1), -1.0, 1.0))).max() < 45.0
    # Both hemispheres, in every axis.
    for axis in range(3):
        assert np.any(points[:, axis] > 0.3) and np.any(points[:, axis] < -0.3)


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 200))
def test_fibonacci_lattice_for_any_count(count: int) -> None:
    points = fibonacci_sphere(count)
    assert points.shape == (count, 3)
    assert_allclose(np.linalg.norm(points, axis=1), 1.0, atol=1e-12)
    z = points[:, 2]
    assert np.all(np.diff(z) < 0.0)  # equal-area bands, one point each, pole to pole


def test_fibonacci_count_must_be_positive() -> None:
    with pytest.raises(ValueError):
        fibonacci_sphere(0)


def test_thirty_targets_alternate_sphere_and_center() -> None:
    targets = trial_targets(CENTER, RADIUS_M, 15)
    assert targets.shape == (30, 3)
    assert_allclose(targets[1::2], np.broadcast_to(CENTER, (15, 3)))
    assert_allclose(targets[0::2], CENTER + RADIUS_M * fibonacci_sphere(15))
    # The trial starts at the center, so every leg is one 15 cm back-and-forth.
    legs = np.linalg.norm(np.diff(np.vstack([CENTER, targets]), axis=0), axis=1)
    assert_allclose(legs, RADIUS_M, atol=1e-12)


# Trial -------------------------------------------------------------------------------------------
def _trial() -> Trial:
    return Trial(trial_targets(CENTER, RADIUS_M, 15), tolerance_m=0.02, dwell_s=1.0)


def _feed(trial: Trial, start_s: float, duration_s: float, position: np.ndarray) -> list[float]:
    """Feed ``position`` every tick for ``duration_s``; returns the times at which a target was validated."""
    reached = []
    for k in range(round(duration_s / TICK_S)):
        now_s = start_s + k * TICK_S
        if trial.update(now_s, position) is not None:
            reached.append(now_s)
    return reached


def test_validated_only_after_dwelling_one_second_inside() -> None:
    trial = _trial()
    first = trial.current_target
    assert first is not None and trial.current_index == 0
    inside = first + np.array([0.019, 0.0, 0.0])
    assert _feed(trial, 0.0, 0.99, inside) == []
    result = trial.update(1.0, inside)
    assert result is not None and result.reached and result.index == 0
    assert result.completion_time_s == pytest.approx(1.0)
    assert trial.current_index == 1
    second = trial.current_target
    assert second is not None
    assert_allclose(second, CENTER)


def test_leaving_the_tolerance_resets_the_dwell() -> None:
    trial = _trial()
    target = trial.current_target
    assert target is not None
    inside, outside = target + np.array([0.0, 0.015, 0.0]), target + np.array([0.0, 0.021, 0.0])
    assert _feed(trial, 0.0, 0.9, inside) == []
    assert trial.update(0.9, outside) is None  # one tick out
    assert _feed(trial, 0.905, 0.99, inside) == []  # 0.905 .. 1.89: still short of a full second
    result = trial.update(1.905, inside)
    assert result is not None
    assert result.completion_time_s == pytest.approx(1.905)  # from the appearance, not the entry


def test_tolerance_is_a_two_centimetre_sphere() -> None:
    trial = _trial()
    target = trial.current_target
    assert target is not None
    assert _feed(trial, 0.0, 2.0, target + np.array([0.0, 0.0, 0.0201])) == []
    assert _feed(trial, 2.0, 2.0, target + np.array([0.0, 0.0145, -0.0145])) == []  # 2.05 cm, diagonal
    assert _feed(trial, 4.0, 1.2, target + np.array([0.0, 0.0, 0.0199])) == [5.0]


def test_completion_time_runs_from_the_appearance() -> None:
    """Target 1 appears when target 0 is validated; its time includes the travel."""
    trial = _trial()
    targets = trial.targets_in_world
    assert _feed(trial, 0.0, 2.0, targets[0]) == [1.0]
    assert _feed(trial, 1.005, 2.995, targets[0]) == []  # still at the old target: not reached
    assert _feed(trial, 4.0, 1.5, targets[1]) == [5.0]
    results = trial.results
    assert [r.index for r in results] == [0, 1]
    assert results[1].appeared_s == pytest.approx(1.0)
    assert results[1].completion_time_s == pytest.approx(4.0)
    assert results[1].position_in_world == pytest.approx(tuple(CENTER))


def test_all_thirty_targets_then_done() -> None:
    trial = _trial()
    now_s = 0.0
    for index, target in enumerate(trial.targets_in_world):
        assert trial.current_index == index
        reached = _feed(trial, now_s, 1.1, target)
        assert len(reached) == 1
        now_s += 1.1
    assert trial.done and trial.current_index is None and trial.current_target is None
    assert len(trial.results) == 30 and all(r.reached for r in trial.results)
    assert trial.update(now_s, trial.targets_in_world[0]) is None
    assert trial.unreached(now_s) == []


def test_unreached_lists_the_current_and_the_never_shown() -> None:
    trial = _trial()
    _feed(trial, 0.0, 1.1, trial.targets_in_world[0])
    trial.update(2.0, np.zeros(3))
    pending = trial.unreached(10.0)
    assert [r.index for r in pending] == list(range(1, 30))
    assert not any(r.reached for r in pending)
    assert pending[0].appeared_s == pytest.approx(1.0)
    assert pending[1].appeared_s == 10.0 and pending[0].completion_time_s is None


def test_zero_dwell_validates_on_entry() -> None:
    trial = Trial(trial_targets(CENTER, RADIUS_M, 15), tolerance_m=0.02, dwell_s=0.0)
    result = trial.update(0.5, trial.targets_in_world[0])
    assert result is not None and result.completion_time_s == 0.0
