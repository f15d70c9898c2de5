"""Percentiles of many groups of values in one sort (numpy's ``linear`` method, bit for bit).

`group_percentile(values, group, n_groups, q)` equals ``np.percentile(values[group == g], q)``
for every group g, with one ``lexsort`` instead of one partition per group: the same order
statistics, the same virtual index ``(n - 1) q / 100`` and numpy's two-sided interpolation
(``a + (b - a) t``, or ``b - (b - a)(1 - t)`` when ``t >= 0.5``), so the numbers are identical.
"""

from __future__ import annotations

import numpy as np


def group_percentile(values: np.ndarray, group: np.ndarray, n_groups: int, q: float) -> np.ndarray:
    """(n_groups,) ``q``-th percentile (0..100) of the finite ``values`` (M,) of each group
    (``group`` (M,) in 0 .. n_groups - 1); NaN for empty groups."""
    values = np.asarray(values, dtype=np.float64)
    group = np.asarray(group, dtype=np.int64)
    order = np.lexsort((values, group))
    v = values[order]
    count = np.bincount(group, minlength=n_groups)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    out = np.full(n_groups, np.nan)
    has = np.flatnonzero(count > 0)
    if has.size == 0:
        return out
    n = count[has]
    vi = (n - 1) * (np.float64(q) / 100)
    prev = np.floor(vi)
    t = vi - prev
    above = vi >= n - 1
    lo = np.where(above, n - 1, prev.astype(np.int64))
    hi = np.where(above, n - 1, lo + 1)
    a, b = v[start[has] + lo], v[start[has] + np.minimum(hi, n - 1)]
    diff = b - a
    res = a + diff * t
    upper = t >= 0.5
    res[upper] = (b - diff * (1 - t))[upper]
    out[has] = res
    return out
