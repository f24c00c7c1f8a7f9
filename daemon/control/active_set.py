"""The QP servo's exact shortcut: a few steps of a primal active-set method, certified by the KKT
conditions, before any call to the QP solver.

The servo's problem is small and strictly convex::

    min 1/2 x^T H x + g^T x   s.t.   low <= x <= high,   C x >= c

Once a guess of the constraints met at the optimum (the *active set*) is right, the optimum is one
linear solve: minimise with those constraints held as equalities (the KKT system below), then check
that every other constraint holds and every multiplier is non-negative. Those two checks are the KKT
conditions of a convex QP, so a guess that passes them gives the QP's own solution, exactly, and no
iterative solver is needed. Tick after tick the active set rarely changes (the effector sliding along
one face, a joint at its speed cap), so the guess is the previous tick's active set (with none, the
constraint the free minimiser breaks most); a wrong guess is corrected a few times, one constraint at
a time (add the most broken constraint, else drop the most negative multiplier), and then left to the
solver: the shortcut never answers unless its answer is certified.

A constraint is numbered: joint ``j``'s lower bound ``j``, its upper bound ``n + j``, row ``i`` of
``C`` ``2 n + i``.

The KKT system of an active set ``A`` (rows ``a_k^T x >= b_k``, a bound's row being ``+- e_j``)::

    [ H   A^T ] [  x ]   [ -g ]
    [ A   0   ] [ -y ] = [  b ]        with multipliers y >= 0 at the optimum.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from common.arrays import FloatArray
from common.linalg import solve_vector

MAX_STEPS = 6  # guesses tried before the solver decides
PRIMAL_TOLERANCE = 1e-10  # a constraint broken by less [rad/s, m/s] holds
DUAL_TOLERANCE = 1e-9  # a multiplier above minus this is non-negative (multipliers here: ~1e-3)
SOLVE_TOLERANCE = 1e-12  # the KKT system's residual a certified solve may leave
FREE_BELOW = -1e19  # a row bound this low is a free row (ProxQP's -1e20 "no bound")


class ActiveSetSolution(NamedTuple):
    """Attributes:
    x: the QP's solution.
    active: the constraints held as equalities (numbered as in the module's docstring), sorted.
    steps: the guesses tried (1: the first was right).
    """

    x: FloatArray
    active: tuple[int, ...]
    steps: int


def _constraint_rows(
    n: int, rows: FloatArray, active: list[int], low: FloatArray, high: FloatArray, row_low: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The rows ``a_k`` and right-hand sides ``b_k`` of the active constraints."""
    matrix = np.zeros((len(active), n))
    rhs = np.empty(len(active))
    for k, index in enumerate(active):
        if index < n:
            matrix[k, index], rhs[k] = 1.0, low[index]
        elif index < 2 * n:
            matrix[k, index - n], rhs[k] = -1.0, -high[index - n]
        else:
            matrix[k], rhs[k] = rows[index - 2 * n], row_low[index - 2 * n]
    return matrix, rhs


def _opposite(n: int, index: int) -> int:
    """The other bound of the same joint (a row has none: itself)."""
    if index < n:
        return index + n
    return index - n if index < 2 * n else index


def _joined(n: int, held: list[int], added: list[int]) -> list[int]:
    """``held`` with ``added``, sorted; a joint's bound in ``added`` replaces its other bound in
    ``held`` (x cannot rest on both ends at once, and the new one is the one broken)."""
    replaced = {_opposite(n, index) for index in added if index < 2 * n}
    return sorted({*(index for index in held if index not in replaced), *added})


def violations(
    x: FloatArray, low: FloatArray, high: FloatArray, rows: FloatArray, row_low: FloatArray
) -> FloatArray:
    """By how much ``x`` breaks each constraint, numbered as in the docstring (<= 0: it holds)."""
    if rows.shape[0]:
        return np.concatenate((low - x, x - high, row_low - rows @ x))
    return np.concatenate((low - x, x - high))


def solve_active_set(
    hessian: FloatArray,
    gradient: FloatArray,
    low: FloatArray,
    high: FloatArray,
    rows: FloatArray,
    row_low: FloatArray,
    guess: tuple[int, ...],
    free_minimiser: FloatArray,
    free_violations: FloatArray | None = None,
) -> ActiveSetSolution | None:
    """The QP's solution from the active set ``guess`` (corrected at most ``MAX_STEPS - 1`` times),
    or None when no guess tried was certified (then the caller's solver decides).

    Args:
        hessian: H, n x n, positive definite.
        gradient: g, n.
        low, high: the bounds on x (low <= high).
        rows, row_low: C (m x n) and c (m); a free row has a lower bound of -1e20 or below.
        guess: constraints believed active (numbered as in the docstring), e.g. the last tick's.
        free_minimiser: ``-H^-1 g``, already computed by the caller.
        free_violations: by how much it breaks each constraint (numbered as above; <= 0: held), if the caller
            has them.
    """
    n = hessian.shape[0]
    broken = (
        free_violations
        if free_violations is not None
        else violations(free_minimiser, low, high, rows, row_low)
    )
    worst = int(broken.argmax())
    if broken[worst] <= PRIMAL_TOLERANCE:  # the free minimiser breaks nothing: it is the solution
        return ActiveSetSolution(free_minimiser, (), 1)
    # The last tick's set (the active set rarely changes from one tick to the next), less the rows
    # that are free this tick and with one end per joint; with none, the constraint the free
    # minimiser breaks most. Each correction changes one constraint.
    held = [index for index in guess if index < 2 * n or row_low[index - 2 * n] > FREE_BELOW]
    active = _joined(n, [], held) if held else [worst]
    for step in range(1, MAX_STEPS + 1):
        if not active or len(active) > n:
            return None  # every constraint released (the free minimiser broke some), or too many
        matrix, rhs = _constraint_rows(n, rows, active, low, high, row_low)
        k = len(active)
        kkt = np.zeros((n + k, n + k))
        kkt[:n, :n] = hessian
        kkt[:n, n:] = matrix.T
        kkt[n:, :n] = matrix
        right = np.concatenate((-gradient, rhs))
        with np.errstate(invalid="ignore", divide="ignore"):  # dependent rows: NaN, the solver decides
            solution = solve_vector(kkt, right)
        # The certificate rests on the solve: a nearly dependent set can give a finite but wrong one.
        if not np.abs(kkt @ solution - right).max() <= SOLVE_TOLERANCE:  # NaN fails too
            return None
        x, multipliers = solution[:n], -solution[n:]
        broken = violations(x, low, high, rows, row_low)
        worst, least = int(broken.argmax()), int(multipliers.argmin())
        feasible = broken[worst] <= PRIMAL_TOLERANCE
        if feasible and multipliers[least] >= -DUAL_TOLERANCE:
            return ActiveSetSolution(x, tuple(active), step)
        # Correct the guess by one constraint: add the one x breaks most; when x breaks none, release
        # the one whose multiplier is most negative (it pulls x onto a constraint it would leave).
        if not feasible:
            active = _joined(n, active, [worst])
        else:
            del active[least]
    return None
