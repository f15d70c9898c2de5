"""Minimum-area rectangles of many 2-D point sets in one pass (the footprints of `pose`).

`min_area_rectangles` gives, for every set, exactly what `features.min_area_rectangle` gives
for it alone (bit for bit: the same hull, the same candidate angles, the same element-wise
operations): each set's convex hull is still Qhull's, but the rotating-calipers step runs once
over all sets, with the hulls padded to a common length by repeating each hull's first vertex
(which changes no maximum or minimum). Fifteen objects cost a handful of numpy calls instead of
fifteen times twenty.
"""

from __future__ import annotations

import numpy as np

from ks_cli.perception.features import hull_2d, min_area_rectangle


def min_area_rectangles(uvs: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """`features.min_area_rectangle` (centre (2,), sides (2,) long first, angle of the long side in
    [-pi/2, pi/2)) of each 2-D point set (M_k, 2) of ``uvs``, the calipers batched over the sets."""
    uvs = [np.asarray(uv, dtype=float) for uv in uvs]
    out: list[tuple[np.ndarray, np.ndarray, float] | None] = [None] * len(uvs)
    hulls = [hull_2d(uv) for uv in uvs]
    batch = [k for k, h in enumerate(hulls) if len(h) >= 3]
    for k in set(range(len(uvs))) - set(batch):  # fewer than 3 hull points: the axis-aligned box
        out[k] = min_area_rectangle(uvs[k])
    if batch:
        for k, res in zip(batch, _calipers([hulls[k] for k in batch])):
            out[k] = res
    return out  # type: ignore[return-value]


def _calipers(hulls: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    sizes = np.array([len(h) for h in hulls])
    start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    H = np.concatenate(hulls)
    seg = np.repeat(np.arange(len(hulls)), sizes)
    nxt = np.arange(len(H)) + 1
    nxt[start + sizes - 1] = start  # each hull's edges close on its first vertex
    edges = H[nxt] - H
    ang_all = np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2)
    # np.unique per hull: sort by (hull, angle), drop repeats within a hull
    order = np.lexsort((ang_all, seg))
    a_sorted, s_sorted = ang_all[order], seg[order]
    first = np.r_[True, (a_sorted[1:] != a_sorted[:-1]) | (s_sorted[1:] != s_sorted[:-1])]
    angles, aseg = a_sorted[first], s_sorted[first]
    c, s = np.cos(angles), np.sin(angles)
    # hull coordinates padded to a common length with each hull's first vertex
    width = int(sizes.max())
    col = np.minimum(np.arange(width)[None, :], sizes[:, None] - 1)
    pick = np.where(np.arange(width)[None, :] < sizes[:, None], start[:, None] + col, start[:, None])
    hx, hy = H[pick, 0][aseg], H[pick, 1][aseg]  # (A, width)
    x = c[:, None] * hx
    x += s[:, None] * hy
    y = c[:, None] * hy
    y -= s[:, None] * hx
    xmax, xmin, ymax, ymin = x.max(1), x.min(1), y.max(1), y.min(1)
    wx, wy = xmax - xmin, ymax - ymin
    area = wx * wy
    a_start = np.flatnonzero(np.r_[True, aseg[1:] != aseg[:-1]])
    best = np.minimum.reduceat(area, a_start)
    hit = np.flatnonzero(area == best[aseg])  # np.argmin: the first of equal areas
    _, where = np.unique(aseg[hit], return_index=True)
    if where.size != len(hulls):  # NaN areas: leave each to the one-set routine
        return [min_area_rectangle(h) for h in hulls]
    ks = hit[where]
    cx, cy = (xmax[ks] + xmin[ks]) / 2, (ymax[ks] + ymin[ks]) / 2
    ck, sk = c[ks], s[ks]
    centres = np.stack([cx * ck - cy * sk, cx * sk + cy * ck], axis=1)
    turn = wy[ks] > wx[ks]
    ang = angles[ks] + np.where(turn, np.pi / 2, 0.0)
    ang = np.mod(ang + np.pi / 2, np.pi) - np.pi / 2
    sides = np.where(turn[:, None], np.stack([wy[ks], wx[ks]], axis=1), np.stack([wx[ks], wy[ks]], axis=1))
    return [(centres[i], sides[i], float(ang[i])) for i in range(len(hulls))]
