"""Input checks shared by the learning core.

`LearningInputError` is both a `ValueError` (scikit-learn habit: bad arguments raise
``ValueError``) and a `ks_cli.errors.KsError`, so that the command line turns it into one line
on stderr and exit code 2 without any translation layer.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ks_cli.errors import KsError


class LearningInputError(KsError, ValueError):
    """Bad input to the learning core (NaNs, wrong shapes, non-positive hyper-parameters...)."""


class NotFittedError(LearningInputError):
    """A model was used before ``fit``."""


def as_finite(x: Any, name: str, ndim: int | tuple[int, ...] | None = None) -> np.ndarray:
    """Return ``x`` as a float array, refusing NaN/inf and wrong dimensionality."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise LearningInputError(f"{name} must be numeric") from None
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        if arr.ndim not in allowed:
            raise LearningInputError(
                f"{name} must have {' or '.join(str(a) for a in allowed)} dimensions, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.sum(~np.isfinite(arr)))
        raise LearningInputError(f"{name} contains {bad} NaN or infinite value(s)")
    return arr


def positive(value: Any, name: str) -> float:
    """A strictly positive finite float, else `LearningInputError`."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise LearningInputError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0.0:
        raise LearningInputError(f"{name} must be positive and finite, got {value!r}")
    return v


def check_fitted(obj: Any, attr: str) -> None:
    """Raise `NotFittedError` when ``obj`` lacks the fitted attribute ``attr``."""
    if getattr(obj, attr, None) is None:
        raise NotFittedError(f"this {type(obj).__name__} is not fitted yet; call fit() first")
