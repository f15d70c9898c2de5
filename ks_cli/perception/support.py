"""The supporting plane (paper Section II-B, Algorithm 1 l. 8-9): the up axis of a cloud without an
extrinsic, the choice of the table among the peeled planes, and the points that stand on it
(PCL's polygonal prism over the convex hull of the table's inliers).
"""

from __future__ import annotations

import numpy as np

from ks_cli.errors import KsError
from ks_cli.perception.segmentation import Plane


def infer_up(dominant: Plane, points: np.ndarray, viewpoint: np.ndarray, threshold: float,
             max_height: float) -> tuple[np.ndarray, str]:
    """The up axis of a cloud without an extrinsic: the dominant plane's normal, signed.

    The sign points toward the sensor (``viewpoint``) when it is more than 0.1 m from the plane
    (a camera looks down on a table), otherwise to the side holding more points between
    ``threshold`` and ``max_height`` from the plane (objects stand on the table).
    Returns the unit up vector and which rule decided.
    """
    n, d = dominant.coefficients[:3], dominant.coefficients[3]
    dv = float(np.asarray(viewpoint, dtype=float) @ n + d)
    if abs(dv) > 0.1:
        return (n if dv > 0 else -n), "dominant plane normal, toward the sensor"
    h = points @ n + d
    above = int(np.count_nonzero((h > threshold) & (h < max_height)))
    below = int(np.count_nonzero((h < -threshold) & (h > -max_height)))
    return (n if above >= below else -n), "dominant plane normal, toward the side with more points"


def choose_table(planes: list[Plane], points: np.ndarray, up: np.ndarray, max_tilt_deg: float,
                 min_fraction: float) -> tuple[int, Plane]:
    """The supporting plane: the highest of the planes whose normal lies within ``max_tilt_deg`` of
    ``up`` and that hold at least ``min_fraction`` of the points.

    With one such plane it is simply the dominant plane closest to up; when a floor and a
    table top are both found, the table is the higher one (objects stand on the table, the
    floor is below it). Returns its index and the plane with its normal turned to ``up``.
    Raises `KsError` when no plane qualifies.
    """
    if not planes:
        raise KsError("no plane found in the cloud (too few points?)")
    up = np.asarray(up, dtype=float)
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    n_points = len(points)
    near = [i for i, p in enumerate(planes) if abs(float(p.normal @ up)) >= cos_tilt]
    if not near:
        tilts = [float(np.degrees(np.arccos(min(1.0, abs(float(p.normal @ up)))))) for p in planes]
        raise KsError(f"no supporting plane within {max_tilt_deg:g} deg of the up axis (planes found at "
                      f"{', '.join(f'{t:.0f}' for t in tilts)} deg); check --extrinsic, --up or --table-max-tilt")
    ok = [i for i in near if planes[i].n_inliers >= min_fraction * n_points]
    if not ok:
        best = max(near, key=lambda i: planes[i].n_inliers)
        raise KsError(f"no supporting plane: the best plane holds {planes[best].n_inliers} of {n_points} points "
                      f"(< {min_fraction:.0%}); raise --plane-threshold, lower --plane-min-fraction or crop the cloud")

    def height(i: int) -> float:
        inl = planes[i].inliers
        return float(np.median(points[inl[:: max(1, inl.size // 2000)]] @ up))

    idx = max(ok, key=height)
    p = planes[idx]
    if float(p.normal @ up) < 0:
        p = Plane(-p.coefficients, p.inliers, -p.ransac_coefficients, p.extent, p.seeded)
    return idx, p


def _octagon(uv: np.ndarray) -> np.ndarray | None:
    """(K, 2) counter-clockwise polygon (K <= 8) of the extreme points of 2-D points (M, 2) along
    u, u + v, v, -(u - v), -u, -(u + v), -v, u - v (consecutive repeats dropped); None when it has
    fewer than 3 vertices. Its vertices are points of the set on their convex hull, so the
    octagon lies inside the hull (Akl-Toussaint)."""
    u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])
    s, d = u + v, u - v
    ext = np.array([u.argmax(), s.argmax(), v.argmax(), d.argmin(), u.argmin(), s.argmin(), v.argmin(), d.argmax()])
    ext = ext[np.r_[True, ext[1:] != ext[:-1]]]
    if ext.size > 1 and ext[0] == ext[-1]:
        ext = ext[:-1]
    return None if ext.size < 3 else uv[ext]


def _strictly_inside(uv: np.ndarray, poly: np.ndarray, margin: float) -> np.ndarray:
    """(M,) mask of the 2-D points more than about ``margin`` inside every edge of the convex
    counter-clockwise polygon ``poly``: cross(edge, p - vertex) > margin (|ex| + |ey|).
    Element-wise on the two coordinate columns (no small matrix products, which a threaded BLAS
    starts slowly on a busy machine)."""
    u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])
    edge = np.concatenate([poly[1:], poly[:1]]) - poly
    inside = np.ones(len(uv), dtype=bool)
    for (ex, ey), (px, py) in zip(edge, poly):
        inside &= ex * v - ey * u > ex * py - ey * px + margin * (abs(ex) + abs(ey))
    return inside


def _hull_candidates(uv: np.ndarray, poly: np.ndarray | None = None) -> np.ndarray:
    """The 2-D points (M, 2) that can be vertices of their convex hull (Akl-Toussaint): points
    strictly inside the octagon of the extreme points along u, v, u + v and u - v are dropped, so
    that Qhull sees a few thousand points instead of the table's tens of thousands (same hull).
    ``poly``: `_octagon` of ``uv`` when the caller has it already."""
    if len(uv) < 64:
        return uv
    if poly is None:
        poly = _octagon(uv)
    if poly is None:
        return uv
    return uv[~_strictly_inside(uv, poly, 1e-9 * (float(np.abs(poly).max()) + 1.0))]


def above_table_mask(points: np.ndarray, table: Plane, planes: list[Plane], *, threshold: float,
                     max_height: float, table_points: np.ndarray | None = None) -> np.ndarray:
    """(N,) mask of the points that stand on the table.

    Removes every plane's inliers, everything within ``threshold`` of the table or below it,
    everything higher than ``max_height`` (m) above it, and (when ``table_points`` are given,
    as PCL's polygonal prism) everything whose projection onto the table falls outside the
    convex hull of the table's inliers.
    """
    keep = np.ones(len(points), dtype=bool)
    for p in planes:
        keep[p.inliers] = False
    h = table.signed_distance(points)
    keep &= (h > threshold) & (h <= max_height)
    if table_points is not None and len(table_points) >= 3 and keep.any():
        from scipy.spatial import ConvexHull, QhullError

        n = table.normal
        a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        basis = np.stack([a, b], axis=1)
        table_uv = table_points @ basis
        poly = _octagon(table_uv)   # the table's extreme-point octagon: hull candidates and the pre-test below
        try:
            hull = ConvexHull(_hull_candidates(table_uv, poly))
        except QhullError:
            return keep
        idx = np.flatnonzero(keep)
        uv = points[idx] @ basis
        # points 1 um inside the octagon of the table's extreme points are inside its hull (the
        # octagon is): only the others are tested against every hull facet
        test = np.arange(idx.size) if poly is None else np.flatnonzero(~_strictly_inside(uv, poly, 1e-6))
        eq = hull.equations  # (F, 3): normal . uv + offset <= 0 inside
        inside = np.all(uv[test] @ eq[:, :2].T + eq[:, 2] <= 1e-9, axis=1)
        keep[idx[test[~inside]]] = False
    return keep
