"""Trajectory similarity scores of Table II (Eqs. A and B as corrected in ``NOTES.md``).

* R (Eq. A): the Pearson correlation coefficient between actual and predicted values,
  ``sum (a - a_bar)(p - p_bar) / sqrt(sum (a - a_bar)^2 sum (p - p_bar)^2)``.
* rMSE (Eq. B): the ordinary root mean squared error ``sqrt(mean((a - p)^2))``.

Both are computed over all points and dimensions (``per_dimension=False``) or per column.
"""

from __future__ import annotations

import numpy as np

from ks_cli.learning._validation import LearningInputError, as_finite


def _pair(actual: np.ndarray, predicted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = as_finite(actual, "actual values")
    p = as_finite(predicted, "predicted values")
    if a.shape != p.shape:
        raise LearningInputError(f"actual {a.shape} and predicted {p.shape} shapes differ")
    if a.size == 0:
        raise LearningInputError("no values to compare")
    if a.ndim == 0:
        a, p = a.reshape(1), p.reshape(1)
    if a.ndim == 1:
        a, p = a[:, None], p[:, None]
    return a.reshape(a.shape[0], -1), p.reshape(p.shape[0], -1)


def _pearson(a: np.ndarray, p: np.ndarray) -> float:
    da, dp = a - a.mean(), p - p.mean()
    den = np.sqrt(np.sum(da * da) * np.sum(dp * dp))
    return float(np.sum(da * dp) / den) if den > 0 else float("nan")


def pearson_r(actual: np.ndarray, predicted: np.ndarray, per_dimension: bool = False) -> float | np.ndarray:
    """Pearson correlation R between actual and predicted trajectory values (Eq. A).

    Parameters
    ----------
    actual, predicted : array-like, shape (M,) or (M, d)
    per_dimension : bool, default False
        False: one R over all points and dimensions (values flattened). True: R per column, shape (d,).

    Returns
    -------
    float or ndarray of shape (d,). NaN where either side is constant.
    """
    a, p = _pair(actual, predicted)
    if per_dimension:
        return np.array([_pearson(a[:, j], p[:, j]) for j in range(a.shape[1])])
    return _pearson(a.ravel(), p.ravel())


def rmse(actual: np.ndarray, predicted: np.ndarray, per_dimension: bool = False) -> float | np.ndarray:
    """Root mean squared error (Eq. B).

    Parameters
    ----------
    actual, predicted : array-like, shape (M,) or (M, d)
    per_dimension : bool, default False

    Returns
    -------
    float or ndarray of shape (d,)
    """
    a, p = _pair(actual, predicted)
    if per_dimension:
        return np.sqrt(np.mean((a - p) ** 2, axis=0))
    return float(np.sqrt(np.mean((a - p) ** 2)))


__all__ = ["pearson_r", "rmse"]
