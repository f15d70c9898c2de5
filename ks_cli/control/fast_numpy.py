"""numpy's own kernels without their Python wrappers, for the control step's small arrays.

A 2 ms control step makes a few hundred numpy calls on arrays of 3 to 42 numbers; there the
wrappers' argument handling costs more than the arithmetic. These functions call the very kernels
the public functions dispatch to, so the results are the same bits (tested against the public
functions in `tests/test_control_fast_numpy.py`):

* `einsum(subscripts, *operands)`: ``np.einsum`` without ``optimize`` runs ``c_einsum`` on its
  arguments unchanged (``numpy._core.einsumfunc``); this calls it directly (~1 us less a call).
* `solve(A, b)`: ``np.linalg.solve`` of a float64 square matrix and a float64 vector runs the
  LAPACK ``gesv`` gufunc ``_umath_linalg.solve1`` with signature ``dd->d``; this calls it directly
  (~4 us less a call). A result that is not finite (a singular or non-finite system) is handed to
  ``np.linalg.solve`` itself, so a singular matrix still raises ``LinAlgError`` (after numpy's
  "invalid value" warning of the first attempt, or its ``FloatingPointError`` under
  ``np.seterr(invalid="raise")``: the wrapper's own ``errstate`` would cost more than the call).

Both fall back to the public functions when numpy's private modules move (another numpy).
"""

from __future__ import annotations

import math

import numpy as np

try:   # numpy >= 2: the kernels the public functions call
    from numpy._core.einsumfunc import c_einsum as _c_einsum
    from numpy.linalg import _umath_linalg
    _solve1 = _umath_linalg.solve1
except (ImportError, AttributeError):  # pragma: no cover - another numpy layout
    _c_einsum = np.einsum
    _solve1 = None

def clip(x: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """``np.clip(x, lo, hi)``'s numbers (``minimum(maximum(x, lo), hi)``, what it computes for
    ``lo <= hi``) without its per-call dispatch."""
    return np.minimum(np.maximum(x, lo), hi)


def clip_floats(values: list[float], lo: list[float], hi: list[float]) -> np.ndarray:
    """`clip` of a few values given as Python floats (lists of one length): ``min(max(v, lo), hi)``
    per element, the same numbers as ``np.minimum(np.maximum(.))``, as a float64 array."""
    return np.array([min(max(v, a), b) for v, a, b in zip(values, lo, hi)], dtype=float)


def einsum(subscripts: str, *operands: np.ndarray) -> np.ndarray:
    """``np.einsum(subscripts, *operands)`` (no ``optimize``, no ``out``): the same numbers."""
    return _c_einsum(subscripts, *operands)


def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(A, b)`` for a real square ``A`` (m, m) and a vector ``b`` (m,), float64: the
    same LAPACK call and numbers (float64 result); a ``b`` of other dimensions goes to
    ``np.linalg.solve``."""
    if _solve1 is None or np.ndim(b) != 1:
        return np.linalg.solve(A, b)
    x = _solve1(A, b, signature="dd->d")   # a singular A: NaN (and numpy's 'invalid' floating-point
    #                                          error, reported as the error state says), then raises below
    if not math.isfinite(float(x.sum())):   # singular or non-finite (or an overflowing sum)
        return np.linalg.solve(A, b)
    return x
