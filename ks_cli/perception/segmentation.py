"""Tabletop segmentation: crop, voxel grid, RANSAC plane peeling with a least-squares refit, table choice,
removal of the planes and of everything not standing on the table (paper Section II-B, Algorithm 1 l. 7-9).

All functions are pure: numpy arrays in, numpy arrays out. RANSAC is Open3D's ``segment_plane``,
seeded through ``open3d.utility.random.seed`` so that a cloud and a seed always give the same
planes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ks_cli.errors import KsError


@dataclass(frozen=True)
class Plane:
    """A plane ``a x + b y + c z + d = 0`` with unit normal (a, b, c).

    Attributes
    ----------
    coefficients : (4,) a, b, c, d (least-squares refit on the RANSAC inliers).
    inliers : (M,) indices into the cloud the plane was fitted on.
    ransac_coefficients : (4,) the plain RANSAC model before the refit.
    extent : (2,) m, spread of the inliers along the plane's two principal in-plane axes (5-95 %).
    """

    coefficients: np.ndarray
    inliers: np.ndarray
    ransac_coefficients: np.ndarray
    extent: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        return self.coefficients[:3]

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.size)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed distances of points (N, 3) to the plane (m, positive on the normal's side)."""
        return points @ self.coefficients[:3] + self.coefficients[3]


def crop(points: np.ndarray, box: tuple[float, float, float, float, float, float] | None) -> np.ndarray:
    """Boolean mask (N,) of points inside ``box = (xmin, ymin, zmin, xmax, ymax, zmax)`` (m); all if None."""
    if box is None:
        return np.ones(len(points), dtype=bool)
    lo, hi = np.asarray(box[:3]), np.asarray(box[3:])
    return np.all((points >= lo) & (points <= hi), axis=1)


def voxel_down_sample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Centroid of the points in each occupied cubic cell of side ``voxel`` (m); (M, 3).

    The grid is anchored at the origin of the frame (so that translating a cloud by whole cells
    gives the same cells). ``voxel <= 0`` returns the points unchanged.
    """
    points = np.asarray(points, dtype=np.float64)
    if voxel <= 0 or len(points) == 0:
        return points
    cells = np.floor(points * (1.0 / voxel)).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    key = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    if int(np.prod(dims)) < 2**31:
        key = key.astype(np.int32)  # sorts faster
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    out = np.zeros((counts.size, 3))
    for k in range(3):
        out[:, k] = np.bincount(inverse, weights=points[:, k], minlength=counts.size)
    return out / counts[:, None]


def fit_plane_lsq(points: np.ndarray) -> np.ndarray:
    """Least-squares (total least squares, SVD) plane (4,) through points (M, 3), unit normal."""
    c = points.mean(axis=0)
    d = points - c
    _, vecs = np.linalg.eigh(d.T @ d)  # smallest eigenvector of the scatter matrix = the normal
    n = vecs[:, 0]
    return np.concatenate([n, [-float(n @ c)]])


def _orient(coeffs: np.ndarray, toward: np.ndarray, is_point: bool) -> np.ndarray:
    n, d = coeffs[:3], coeffs[3]
    s = (n @ toward + d) if is_point else (n @ toward)
    return coeffs if s >= 0 else -coeffs


def _inplane_extent(points: np.ndarray, normal: np.ndarray) -> np.ndarray:
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    if len(points) > 5000:
        points = points[:: len(points) // 5000 + 1]
    uv = np.stack([points @ a, points @ b], axis=1)
    uv = uv - uv.mean(axis=0)
    if len(uv) < 3:
        return np.zeros(2)
    _, vecs = np.linalg.eigh(uv.T @ uv)
    proj = uv @ vecs[:, ::-1]
    lo, hi = np.percentile(proj, [5, 95], axis=0)
    return hi - lo


def ransac_plane(points: np.ndarray, threshold: float, iterations: int, seed: int,
                 max_sample: int = 2_000) -> tuple[np.ndarray, np.ndarray]:
    """Open3D RANSAC plane on points (N, 3): (coefficients (4,), inlier indices), seeded.

    Hypotheses are scored on a random subset of ``max_sample`` points when the cloud is larger
    (drawn with ``numpy.random.default_rng(seed)``; 0 = all points); the inliers are then
    selected on the whole cloud. With 10,000 points a plane holding 5 % of the cloud is scored
    on about 500 of its points, plenty to rank hypotheses, and the RANSAC time no longer grows
    with the resolution.
    """
    from ks_cli._o3d import o3d

    pts = np.ascontiguousarray(points, dtype=np.float64)
    sample = pts
    if 0 < max_sample < len(pts):
        rng = np.random.default_rng(int(seed))
        sample = pts[np.sort(rng.integers(0, len(pts), size=max_sample))]  # with replacement: O(max_sample)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sample))
    o3d.utility.random.seed(int(seed))
    model, inliers = pcd.segment_plane(distance_threshold=float(threshold), ransac_n=3,
                                       num_iterations=int(iterations), probability=1.0)
    model = np.asarray(model, dtype=float)
    if sample is not pts:
        inliers = np.flatnonzero(np.abs(pts @ model[:3] + model[3]) <= threshold)
    return model, np.asarray(inliers, dtype=np.int64)


def peel_planes(
    points: np.ndarray,
    threshold: float,
    iterations: int,
    max_planes: int,
    stop_fraction: float,
    seed: int,
    *,
    min_extent: float = 0.25,
    min_fraction: float = 0.05,
    max_sample: int = 2_000,
    connect_radius: float = 0.012,
    viewpoint: np.ndarray | None = None,
    up: np.ndarray | None = None,
) -> list[Plane]:
    """Find up to ``max_planes`` planes, largest first, removing each one's inliers before the next.

    Each RANSAC plane is refitted by least squares on its inliers and its inliers re-selected
    with the refitted plane (PCL's optimise-coefficients step). Peeling stops when fewer than
    ``stop_fraction`` of the points remain, or when the largest connected piece (links shorter
    than ``connect_radius``) of the next plane's inliers is smaller than ``min_extent`` (m, along
    either in-plane axis: an object face or a slice through coplanar objects, not a table or
    wall), or the plane holds fewer than ``min_fraction`` of the points. Normals point toward ``up`` when given, else toward
    ``viewpoint`` (default: the frame's origin, the sensor of a raw cloud).

    Parameters
    ----------
    points : (N, 3) cloud (m).
    threshold : m, RANSAC inlier distance.
    iterations : RANSAC iterations per plane.
    max_sample : points on which RANSAC scores its hypotheses (`ransac_plane`).
    seed : plane i is searched with Open3D's generator seeded ``seed + i``.

    Returns
    -------
    planes : list of `Plane` (inlier indices into ``points``). The first plane is always kept if it
    has at least 3 inliers; the caller decides whether it is good enough.
    """
    n_total = len(points)
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=float)
    remaining = np.arange(n_total)
    planes: list[Plane] = []
    for i in range(max(1, int(max_planes))):
        if i > 0 and remaining.size < stop_fraction * n_total:
            break
        if remaining.size < 3:
            break
        sub = points[remaining]
        model, inl = ransac_plane(sub, threshold, iterations, seed + i, max_sample)
        if inl.size < 3:
            break
        refit = fit_plane_lsq(sub[inl])
        inl = np.flatnonzero(np.abs(sub @ refit[:3] + refit[3]) <= threshold)
        if inl.size >= 3:
            refit = fit_plane_lsq(sub[inl])
        refit = _orient(refit, up, False) if up is not None else _orient(refit, vp, True)
        model = _orient(model, refit[:3], False)
        extent = _inplane_extent(sub[inl], refit[:3])
        if i > 0:
            # a further plane must be one contiguous surface (a wall, the floor), not a slice through
            # several objects that happen to be coplanar within the threshold
            from ks_cli.perception.clustering import euclidean_clusters

            # on a grid of the link length (links up to 1.5 cells): bounded cost on a large floor or wall
            pts_in = voxel_down_sample(sub[inl], connect_radius)
            comp = euclidean_clusters(pts_in, 1.5 * connect_radius, 1)
            largest = _inplane_extent(pts_in[comp == 0], refit[:3])
            if min(largest) < min_extent or inl.size < min_fraction * n_total:
                break
        planes.append(Plane(refit, remaining[inl], model, extent))
        remaining = np.delete(remaining, inl)
    return planes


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
        p = Plane(-p.coefficients, p.inliers, -p.ransac_coefficients, p.extent)
    return idx, p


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
        try:
            hull = ConvexHull(table_points @ basis)
        except QhullError:
            return keep
        idx = np.flatnonzero(keep)
        uv = points[idx] @ basis
        eq = hull.equations  # (F, 3): normal . uv + offset <= 0 inside
        inside = np.all(uv @ eq[:, :2].T + eq[:, 2] <= 1e-9, axis=1)
        keep[idx[~inside]] = False
    return keep
