"""Small dense linear algebra at the cost a control tick can pay: numpy's own LAPACK kernels, called
without the public wrappers' argument handling.

``np.linalg.solve`` and ``np.linalg.svd`` spend most of their time on a 6 x 6 or 6 x 7 matrix in
Python: checking shapes and types and setting up a floating-point-error context, several times the
LAPACK call itself. The kernels here are the gufuncs those wrappers call (``numpy.linalg._umath_linalg``),
so the numbers are the same bits; where this numpy lays them out differently, the public function is
used.
"""

from __future__ import annotations

import numpy as np

from common.arrays import FloatArray

_KERNELS = getattr(np.linalg, "_umath_linalg", None)
_SOLVE_VECTOR = getattr(_KERNELS, "solve1", None)
_SINGULAR_VALUES = getattr(_KERNELS, "svd", None)


def solve_vector(matrix: FloatArray, vector: FloatArray) -> FloatArray:
    """``x`` with ``matrix @ x = vector``: ``np.linalg.solve`` for a float64 square matrix and a
    vector, the same bits; never raises. Where numpy would raise (a singular matrix: an undamped
    servo exactly at a singularity) the solution is NaN, which the output limiter turns into a fault
    and a ramp down, never an exception in the tick (the kernel warns once, as numpy does for an
    invalid operation); a non-finite matrix gives what numpy gives (NaN)."""
    if _SOLVE_VECTOR is not None:
        solution: FloatArray = _SOLVE_VECTOR(matrix, vector, signature="dd->d")
        return solution
    try:
        return np.asarray(np.linalg.solve(matrix, vector), dtype=np.float64)
    except np.linalg.LinAlgError:
        return np.full(vector.shape, np.nan)


def singular_values(matrix: FloatArray) -> list[float]:
    """The singular values of a finite float64 2-D ``matrix``, largest first, as floats:
    ``np.linalg.svd(matrix, compute_uv=False)``, the same bits."""
    if _SINGULAR_VALUES is not None:
        values: list[float] = _SINGULAR_VALUES(matrix, signature="d->d").tolist()
        if values and values[-1] == values[-1]:  # NaN: it did not converge; numpy raises
            return values
    return list(np.linalg.svd(matrix, compute_uv=False).tolist())
