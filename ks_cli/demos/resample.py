"""Resampling of demonstrations onto a uniform time grid (pure numpy)."""

from __future__ import annotations

import numpy as np

from ks_cli.demos.model import Demonstration


def uniform_grid(duration: float, rate: float) -> np.ndarray:
    """Uniform time grid ``k / rate`` for ``k = 0 .. floor(duration * rate)``.

    Parameters
    ----------
    duration : float
        Length of the demonstration in seconds (>= 0).
    rate : float
        Sample rate in Hz (> 0).

    Returns
    -------
    t : ndarray, shape (floor(duration * rate) + 1,)
        Times in seconds; the last one is <= `duration`.
    """
    if rate <= 0:
        raise ValueError(f"rate must be > 0 Hz, got {rate}")
    n = int(np.floor(duration * rate + 1e-9)) + 1
    return np.arange(n, dtype=float) / rate


def interpolate_linear(t: np.ndarray, q: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation of every column of `q` at `t_new` (vectorised over columns).

    Parameters
    ----------
    t : ndarray, shape (T,)
        Strictly increasing sample times.
    q : ndarray, shape (T, J)
        Samples.
    t_new : ndarray, shape (N,)
        Query times within ``[t[0], t[-1]]`` (clamped otherwise).

    Returns
    -------
    ndarray, shape (N, J)
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    t_new = np.clip(np.asarray(t_new, dtype=float), t[0], t[-1])
    i = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, t.size - 2)
    w = ((t_new - t[i]) / (t[i + 1] - t[i]))[:, None]
    return q[i] * (1.0 - w) + q[i + 1] * w


def resample_demo(demo: Demonstration, rate: float) -> Demonstration:
    """The demonstration on the uniform grid `uniform_grid` (linear interpolation, phases kept).

    `demo.t` must start at 0 and increase strictly. Phase boundaries are kept in seconds and
    clipped to the new duration.
    """
    t_new = uniform_grid(demo.duration, rate)
    q_new = interpolate_linear(demo.t, demo.q, t_new)
    end = float(t_new[-1])
    phases = {k: (min(max(s, 0.0), end), min(max(e, 0.0), end)) for k, (s, e) in demo.phases.items()}
    return Demonstration(
        name=demo.name, t=t_new, q=q_new, joints=demo.joints, object=demo.object, object_size=demo.object_size,
        object_shape=demo.object_shape, phases=phases, source=demo.source, fmt=demo.fmt,
    )


__all__ = ["uniform_grid", "interpolate_linear", "resample_demo"]
