"""Percentiles of small 1-D arrays without ``np.percentile``'s per-call overhead, bit for bit.

``np.percentile`` costs ~50 us per call whatever the size (argument handling, a general
partition); the pipeline takes a few dozen per frame (object top heights, piece tops, plane
extents). `percentile` computes numpy's ``linear`` method itself: the virtual index
``(n - 1) q / 100``, the two order statistics around it by one ``np.partition``, and numpy's
two-sided interpolation (``a + (b - a) t``, or ``b - (b - a)(1 - t)`` when ``t >= 0.5``), so the
result equals ``np.percentile(a, q)`` exactly for finite values.
"""

from __future__ import annotations

import math

import numpy as np


def percentile(a: np.ndarray, q: float) -> float:
    """``np.percentile(a, q)`` (linear method) of a non-empty 1-D array of finite values."""
    a = np.asarray(a, dtype=np.float64)
    n = a.size
    if n == 0:
        raise ValueError("percentile of an empty array")
    vi = (n - 1) * (np.float64(q) / 100)
    if vi >= n - 1:
        return float(a.max())
    lo = int(math.floor(vi))
    if lo < 0:
        return float(a.min())
    part = np.partition(a, (lo, lo + 1))
    x, y = part[lo], part[lo + 1]
    t = vi - lo
    diff = y - x
    return float(y - diff * (1 - t)) if t >= 0.5 else float(x + diff * t)
