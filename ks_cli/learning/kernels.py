"""Stationary kernels of the paper (Eqs. C, D, E as corrected in ``NOTES.md``).

Each kernel is a function of two time vectors returning the Gram matrix
``K[i, j] = k(t1[i], t2[j])`` with lag ``d = t1[i] - t2[j]``:

* exponential (Eq. C): ``s2 * exp(-|d| / l)``
* Gaussian (Eq. D): ``s2 * exp(-d^2 / (2 l^2))``
* Cauchy (Eq. E, the rational-quadratic form): ``s2 * (1 + d^2 / (2 alpha l^2))^(-alpha)``

All three are positive semi-definite for ``l > 0``, ``s2 > 0``, ``alpha > 0``. The Cauchy kernel
tends to the Gaussian one as ``alpha -> inf``.

The original KMP's kernel ``exp(-h d^2)`` is the Gaussian kernel with ``l = 1 / sqrt(2 h)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ks_cli.learning._validation import LearningInputError, as_finite, positive

KERNEL_NAMES: tuple[str, ...] = ("exponential", "gaussian", "cauchy")


def _lags(t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    a = as_finite(t1, "t1", ndim=(0, 1)).reshape(-1)
    b = as_finite(t2, "t2", ndim=(0, 1)).reshape(-1)
    return a[:, None] - b[None, :]


def exponential(t1: np.ndarray, t2: np.ndarray, length_scale: float = 1.0, signal_variance: float = 1.0,
                **_: float) -> np.ndarray:
    """Exponential (Ornstein-Uhlenbeck) kernel, Eq. C: ``s2 exp(-|d| / l)``.

    Parameters
    ----------
    t1 : array-like, shape (n,)
    t2 : array-like, shape (m,)
    length_scale : float, l > 0 (units of t)
    signal_variance : float, s2 > 0

    Returns
    -------
    ndarray, shape (n, m)
    """
    l_ = positive(length_scale, "length_scale")
    s2 = positive(signal_variance, "signal_variance")
    return s2 * np.exp(-np.abs(_lags(t1, t2)) / l_)


def gaussian(t1: np.ndarray, t2: np.ndarray, length_scale: float = 1.0, signal_variance: float = 1.0,
             **_: float) -> np.ndarray:
    """Gaussian (squared-exponential) kernel, Eq. D: ``s2 exp(-d^2 / (2 l^2))``.

    Parameters
    ----------
    t1 : array-like, shape (n,)
    t2 : array-like, shape (m,)
    length_scale : float, l > 0 (units of t)
    signal_variance : float, s2 > 0

    Returns
    -------
    ndarray, shape (n, m)
    """
    l_ = positive(length_scale, "length_scale")
    s2 = positive(signal_variance, "signal_variance")
    d = _lags(t1, t2)
    return s2 * np.exp(-0.5 * (d / l_) ** 2)


def cauchy(t1: np.ndarray, t2: np.ndarray, length_scale: float = 1.0, signal_variance: float = 1.0,
           alpha: float = 1.0, **_: float) -> np.ndarray:
    """Cauchy (rational-quadratic) kernel, Eq. E: ``s2 (1 + d^2 / (2 alpha l^2))^-alpha``.

    Parameters
    ----------
    t1 : array-like, shape (n,)
    t2 : array-like, shape (m,)
    length_scale : float, l > 0 (units of t)
    signal_variance : float, s2 > 0
    alpha : float, mixing coefficient > 0 (alpha = 1: the Cauchy density's form)

    Returns
    -------
    ndarray, shape (n, m)
    """
    l_ = positive(length_scale, "length_scale")
    s2 = positive(signal_variance, "signal_variance")
    a = positive(alpha, "alpha")
    d = _lags(t1, t2)
    return s2 * (1.0 + d**2 / (2.0 * a * l_**2)) ** (-a)


KERNELS: dict[str, Callable[..., np.ndarray]] = {
    "exponential": exponential,
    "gaussian": gaussian,
    "cauchy": cauchy,
}


def get_kernel(name: str) -> Callable[..., np.ndarray]:
    """The kernel function called ``name`` (one of `KERNEL_NAMES`)."""
    key = str(name).strip().lower()
    if key not in KERNELS:
        raise LearningInputError(f"unknown kernel {name!r}; expected one of {', '.join(KERNEL_NAMES)}")
    return KERNELS[key]


__all__ = ["KERNEL_NAMES", "KERNELS", "exponential", "gaussian", "cauchy", "get_kernel"]
