"""The tick's linear-algebra kernels (common.linalg) give numpy's public functions' bits and errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from common.linalg import singular_values, solve_vector

FINITE = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (6, 7), elements=FINITE), arrays(np.float64, 6, elements=FINITE))
def test_damped_solve_is_numpys_to_the_bit(jacobian: np.ndarray, twist: np.ndarray) -> None:
    gram = jacobian @ jacobian.T + 0.05**2 * np.eye(6)  # what the servo solves: never singular
    assert np.array_equal(solve_vector(gram, twist), np.linalg.solve(gram, twist))


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (6, 7), elements=FINITE))
def test_singular_values_are_numpys_to_the_bit(jacobian: np.ndarray) -> None:
    assert singular_values(jacobian) == np.linalg.svd(jacobian, compute_uv=False).tolist()


def test_a_singular_matrix_gives_nan_where_numpy_raises() -> None:
    # An undamped servo (damping 0 is allowed) exactly at a singularity: never an exception in the tick.
    singular = np.zeros((6, 6))
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(singular, np.ones(6))
    with np.errstate(invalid="ignore"):
        assert np.isnan(solve_vector(singular, np.ones(6))).all()


@pytest.mark.parametrize("bad", [np.full((6, 6), np.nan), np.where(np.eye(6) > 0, np.inf, 0.0)])
def test_a_non_finite_matrix_gives_what_numpy_gives(bad: np.ndarray) -> None:
    with np.errstate(invalid="ignore"):
        expected = np.linalg.solve(bad, np.ones(6))
        assert np.array_equal(solve_vector(bad, np.ones(6)), expected, equal_nan=True)


def test_an_undamped_servo_at_a_singularity_gives_a_non_finite_command_not_an_exception() -> None:
    from daemon.control.resolved_rate import damped_least_squares

    rank_deficient = np.zeros((6, 7))
    rank_deficient[0, 0] = 1.0  # one direction only: J J^T is singular, and damping 0 leaves it so
    with np.errstate(invalid="ignore"):
        velocities = damped_least_squares(rank_deficient, np.ones(6), damping=0.0)
    assert velocities.shape == (7,) and not np.isfinite(velocities).all()
