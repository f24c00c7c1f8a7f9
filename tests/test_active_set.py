"""The QP servo's active-set shortcut answers only with the QP's own solution (certified by the KKT
conditions), finds it from the right guess in one solve, and leaves what it cannot certify (a wrong
guess it cannot correct in time, an infeasible problem) to the solver."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from proxsuite import proxqp  # type: ignore[import-untyped]

from common.arrays import FloatArray
from daemon.control.active_set import solve_active_set

N = 7
FREE = -1e20


def _problem(seed: int, rows: int) -> tuple[FloatArray, ...]:
    """A servo-like QP: H = J^T J + lambda^2 I (J 6 x 7), a target far enough to bind some bounds,
    and ``rows`` half-spaces ``C x >= c``."""
    rng = np.random.default_rng(seed)
    jacobian = rng.normal(size=(6, N))
    hessian = jacobian.T @ jacobian + 1e-3 * np.eye(N)
    gradient = -jacobian.T @ rng.normal(scale=2.0, size=6)
    centre = rng.normal(scale=0.3, size=N)
    half = rng.uniform(0.05, 1.0, size=N)
    low, high = centre - half, centre + half
    low, high = np.minimum(low, 0.0), np.maximum(high, 0.0)  # 0 is feasible: the rows pass through it
    matrix = rng.normal(size=(rows, N))
    row_low = -rng.uniform(0.0, 0.5, size=rows)  # C 0 = 0 >= c: feasible
    return hessian, gradient, low, high, matrix, row_low


def _reference(hessian: FloatArray, gradient: FloatArray, low: FloatArray, high: FloatArray,
               rows: FloatArray, row_low: FloatArray) -> FloatArray:  # fmt: skip
    """ProxQP at tight tolerances, cold (its answer sits within ~1e-8 of the exact one: a constraint
    it holds may show a slack of a few 1e-9)."""
    m = rows.shape[0]
    solver = proxqp.dense.QP(N, 0, m, True)
    solver.settings.eps_abs, solver.settings.eps_rel = 1e-12, 0.0
    solver.settings.max_iter = 10_000
    matrices = (rows, row_low, np.full(m, 1e20)) if m else (None, None, None)
    solver.init(hessian, gradient, None, None, *matrices, low, high)
    solver.solve()
    assert solver.results.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
    return np.array(solver.results.x)


def _tight(
    x: FloatArray, low: FloatArray, high: FloatArray, rows: FloatArray, row_low: FloatArray
) -> tuple[int, ...]:
    slack = np.concatenate((x - low, high - x, rows @ x - row_low))
    return tuple(np.flatnonzero(slack < 1e-6).tolist())  # ProxQP stops a few 1e-9 inside


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), row_count=st.integers(0, 4), guess_seed=st.integers(0, 2**16))
def test_whatever_it_answers_is_the_qp_solution(seed: int, row_count: int, guess_seed: int) -> None:
    hessian, gradient, low, high, rows, row_low = _problem(seed, row_count)
    free = np.linalg.solve(hessian, -gradient)
    # Any guess at all, right or wrong: an answer is certified or withheld.
    guess_rng = np.random.default_rng(guess_seed)
    guess = tuple(sorted(set(guess_rng.integers(0, 2 * N + row_count, size=3).tolist())))
    answer = solve_active_set(hessian, gradient, low, high, rows, row_low, guess, free)
    if answer is not None:
        np.testing.assert_allclose(
            answer.x, _reference(hessian, gradient, low, high, rows, row_low), atol=1e-7
        )
        assert np.all(answer.x >= low - 1e-10) and np.all(answer.x <= high + 1e-10)
        assert np.all(rows @ answer.x >= row_low - 1e-10)


@pytest.mark.parametrize("seed", range(40))
def test_from_the_right_guess_one_solve_gives_the_solution(seed: int) -> None:
    hessian, gradient, low, high, rows, row_low = _problem(seed, 3)
    reference = _reference(hessian, gradient, low, high, rows, row_low)
    guess = _tight(reference, low, high, rows, row_low)
    free = np.linalg.solve(hessian, -gradient)
    answer = solve_active_set(hessian, gradient, low, high, rows, row_low, guess, free)
    if not guess:  # nothing binds: the free minimiser is the solution, and said to be
        assert answer is not None and answer.active == () and np.array_equal(answer.x, free)
        return
    assert answer is not None
    assert answer.steps == 1 and answer.active == guess
    np.testing.assert_allclose(answer.x, reference, atol=1e-7)


def test_a_row_the_free_minimiser_breaks_is_found_without_a_guess() -> None:
    """min ||x - (1, 0, ...)||^2 with x_0 <= 0.5 as a row: the answer puts x_0 on the row."""
    hessian, gradient = np.eye(N), -np.eye(N)[0]
    low, high = np.full(N, -10.0), np.full(N, 10.0)
    rows, row_low = -np.eye(N)[:1], np.array([-0.5])  # -x_0 >= -0.5
    answer = solve_active_set(hessian, gradient, low, high, rows, row_low, (), -gradient)
    assert answer is not None
    assert answer.active == (2 * N,)  # the row, numbered after the 2 n bounds
    np.testing.assert_allclose(answer.x, 0.5 * np.eye(N)[0], atol=1e-15)


def test_a_wrong_guess_is_corrected_one_constraint_at_a_time() -> None:
    """The guess holds a lower bound the solution leaves: its multiplier is negative, it is released."""
    hessian, gradient = np.eye(N), -np.eye(N)[0]  # the free minimiser: x = e_0
    low, high = np.full(N, -1.0), np.full(N, 0.5)  # x_0 <= 0.5 binds
    rows, row_low = np.zeros((0, N)), np.zeros(0)
    answer = solve_active_set(
        hessian, gradient, low, high, rows, row_low, (1,), -gradient
    )  # x_1 >= -1: wrong
    assert answer is not None
    assert answer.active == (N,)  # x_0's upper bound
    assert answer.steps == 3  # {x_1 low} breaks x_0 <= 0.5: add it; then release x_1's bound
    np.testing.assert_allclose(answer.x, 0.5 * np.eye(N)[0], atol=1e-15)


def test_an_infeasible_problem_is_never_answered() -> None:
    """x_0 >= 0.2 and x_0 <= 0.1 as rows: no x, so no certificate; the solver must say so."""
    hessian, gradient = np.eye(N), np.zeros(N)
    low, high = np.full(N, -1.0), np.full(N, 1.0)
    rows = np.vstack((np.eye(N)[0], -np.eye(N)[0]))
    row_low = np.array([0.2, -0.1])
    for guess in ((), (2 * N,), (2 * N + 1,), (2 * N, 2 * N + 1)):
        assert solve_active_set(hessian, gradient, low, high, rows, row_low, guess, np.zeros(N)) is None


def test_free_rows_never_enter_the_active_set() -> None:
    hessian, gradient, low, high, rows, _ = _problem(3, 3)
    row_low = np.full(3, FREE)
    free = np.linalg.solve(hessian, -gradient)
    answer = solve_active_set(hessian, gradient, low, high, rows, row_low, (), free)
    assert answer is None or all(index < 2 * N for index in answer.active)
