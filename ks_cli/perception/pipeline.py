"""The perception pipeline (paper Section II-B, Algorithm 1 lines 7-12) as one library call.

``perceive(points, params, classifier, viewpoint)``: crop -> voxel grid -> RANSAC plane peeling
with least-squares refit -> table choice -> removal of plane inliers and of everything not
standing on the table -> Euclidean clustering (Eq. 5) -> features -> RBF-SVM label ->
shape-prior corrected pose, every stage timed. Pure: numpy in, `PerceptionResult` out.

Also here: `training_samples` (labelled feature vectors from simulated scenes with per-point
ground truth) and `evaluate_scenes` (accuracy, confusion matrix and centroid errors on
held-out scenes).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ks_cli.errors import KsError
from ks_cli.perception.classifier import UNLABELLED, ClusterClassifier, confusion_matrix
from ks_cli.perception.clustering import euclidean_clusters
from ks_cli.perception.features import FEATURE_NAMES, FEATURE_SET, cluster_features
from ks_cli.perception.grid_clustering import organised_clusters
from ks_cli.perception.pose import estimate_pose
from ks_cli.perception.segmentation import (
    Plane,
    above_table_mask,
    choose_table,
    crop,
    infer_up,
    peel_planes,
    voxel_down_sample,
)
from ks_cli.perception.splitting import split_clusters_two_grids

OBJECT_RULES = ("on-support", "all")


@dataclass(frozen=True)
class PerceptionParams:
    """Every parameter of the pipeline (metres, counts, degrees). Defaults suit a RealSense-class
    camera 0.5-1 m from a table. CLI option names in brackets.

    voxel_size : m, voxel grid cell (0 = no down-sampling) [--voxel-size].
    crop_box : (xmin, ymin, zmin, xmax, ymax, zmax) m in the cloud's own frame, or None [--crop-box].
    plane_threshold : m, RANSAC inlier distance; also the height above the table below which
        points are removed [--plane-threshold].
    plane_iterations : RANSAC iterations per plane, at most [--plane-iterations].
    ransac_sample : RANSAC scores hypotheses on this many random points (0 = all) [--ransac-sample].
    ransac_probability : RANSAC stops before ``plane_iterations`` once it has drawn an all-inlier
        sample of the best plane so far with this probability (adaptive bound
        log(1 - p) / log(1 - w^3), w = that plane's inlier fraction); 1 = always run every
        iteration (library only; deterministic for a seed either way).
    max_planes : peel off up to this many planes, largest first [--max-planes].
    plane_stop_fraction : stop peeling when fewer than this fraction of the points remain [--plane-stop-fraction].
    plane_min_extent : m, a further plane must span at least this along both in-plane axes (else
        it is an object face and peeling stops) [--plane-min-extent].
    plane_min_fraction : the table must hold at least this fraction of the points [--plane-min-fraction].
    up : (3,) the base frame's up axis, or None to take it from the dominant plane [--up].
    table_max_tilt_deg : deg, the table's normal lies within this of ``up`` [--table-max-tilt].
    max_height : m, points higher than this above the table are dropped [--max-height].
    hull_filter : keep only points above the convex hull of the table's inliers [--hull/--no-hull].
    cluster_tolerance : m, Euclidean clustering radius eps [--cluster-tolerance].
    min_cluster_size, max_cluster_size : points per cluster (M_np of Eq. 5 is the minimum)
        [--min-cluster-size, --max-cluster-size].
    min_confidence : below this class probability a cluster is ``unknown`` [--min-confidence].
    normal_radius, fpfh_radius : m, feature search radii; fpfh_voxel : m, FPFH thinning grid.
    fpfh_max_points : a cluster is thinned on a coarser grid until at most this many points go
        into its FPFH; stats_max_points : spacing and curvature statistics are taken at this
        many evenly spread points of a cluster (library only; `features.cluster_features`).
    objects : ``on-support`` keeps the clusters standing on the table (plane inliers, points
        off the table's hull, below it or higher than ``max_height`` removed); ``all`` keeps every
        cluster left after the planes are peeled (PCL's cluster-extraction tutorial) [--objects].
    split : split the Euclidean clusters at concave creases (LCCP-style, `splitting`) [--split/--no-split].
    split_cell : m, patch size of the splitting [--split-cell].
    concavity_tolerance_deg : deg, concave links flatter than this are kept [--concavity-tolerance].
    smoothness_deg : deg, patches whose normals differ by less than this form one smooth facet
        before the convexity merge [--smoothness].
    stride : organised (H, W, 3) input only: keep every ``stride``-th pixel along both image
        axes before the voxel grid (1 = all) [--stride].
    seed : seeds Open3D's RANSAC [--seed].
    """

    voxel_size: float = 0.004
    crop_box: tuple[float, float, float, float, float, float] | None = None
    plane_threshold: float = 0.007
    plane_iterations: int = 200
    ransac_sample: int = 2_000
    ransac_probability: float = 0.999
    max_planes: int = 3
    plane_stop_fraction: float = 0.2
    plane_min_extent: float = 0.25
    plane_min_fraction: float = 0.05
    up: tuple[float, float, float] | None = (0.0, 0.0, 1.0)
    table_max_tilt_deg: float = 25.0
    max_height: float = 0.5
    hull_filter: bool = True
    cluster_tolerance: float = 0.012
    min_cluster_size: int = 15
    max_cluster_size: int = 50_000
    min_confidence: float = 0.5
    normal_radius: float = 0.02
    fpfh_radius: float = 0.03
    fpfh_voxel: float = 0.008
    fpfh_max_points: int = 128
    stats_max_points: int = 256
    objects: str = "on-support"
    split: bool = True
    split_cell: float = 0.01
    concavity_tolerance_deg: float = 10.0
    smoothness_deg: float = 13.0
    stride: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if self.objects not in OBJECT_RULES:
            raise KsError(f"--objects must be one of {', '.join(OBJECT_RULES)}, got '{self.objects}'")
        if not 0.001 <= self.split_cell <= 0.2:
            raise KsError(f"--split-cell must lie in [0.001, 0.2] m, got {self.split_cell:g}")
        if not 0.0 <= self.concavity_tolerance_deg < 90.0:
            raise KsError(f"--concavity-tolerance must lie in [0, 90) degrees, got {self.concavity_tolerance_deg:g}")
        if not 0.0 < self.smoothness_deg < 90.0:
            raise KsError(f"--smoothness must lie in (0, 90) degrees, got {self.smoothness_deg:g}")
        if int(self.stride) < 1:
            raise KsError(f"--stride must be at least 1, got {self.stride}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["crop_box"] = None if self.crop_box is None else list(self.crop_box)
        d["up"] = None if self.up is None else list(self.up)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PerceptionParams:
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        if known.get("crop_box") is not None:
            known["crop_box"] = tuple(float(v) for v in known["crop_box"])
        if known.get("up") is not None:
            known["up"] = tuple(float(v) for v in known["up"])
        return cls(**known)


@dataclass
class PerceivedObject:
    """One object: label, confidence, point count, pose (base frame, m) and its points (M, 3)."""

    label: str
    confidence: float
    n_points: int
    centroid: np.ndarray
    centroid_raw: np.ndarray
    orientation_wxyz: np.ndarray
    extent: np.ndarray
    points: np.ndarray
    rotation: np.ndarray
    prior: str
    correction: np.ndarray
    radius: float = float("nan")
    features: np.ndarray | None = None
    probabilities: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The JSON summary of the object (issue 4's keys, metres)."""
        return {
            "label": self.label,
            "confidence": float(self.confidence) if np.isfinite(self.confidence) else None,  # None: no classifier
            "n_points": int(self.n_points),
            "centroid": [float(v) for v in self.centroid],
            "centroid_raw": [float(v) for v in self.centroid_raw],
            "orientation_wxyz": [float(v) for v in self.orientation_wxyz],
            "extent": [float(v) for v in self.extent],
            "shape_prior": self.prior,
            "centroid_correction": float(np.linalg.norm(self.correction)),
        }


@dataclass
class PerceptionResult:
    """Output of `perceive`.

    planes : every peeled `Plane` (inlier indices refer to ``cloud``); table_index : which is the table.
    objects : `PerceivedObject` list, largest cluster first.
    cloud : (M, 3) the cropped, down-sampled cloud in the base frame; cluster_labels : (M,) cluster
        of each point of ``cloud`` (-1: not an object).
    n_input_points, n_dropped_invalid, n_cropped : counts; timings : seconds per stage; warnings.
    """

    planes: list[Plane]
    table_index: int
    objects: list[PerceivedObject]
    cloud: np.ndarray
    cluster_labels: np.ndarray
    viewpoint: np.ndarray
    up: np.ndarray
    up_rule: str = "given"
    n_input_points: int = 0
    _n_dropped_invalid: int | None = None
    n_cropped: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    n_planes_reused: int = 0
    input_index: np.ndarray | None = None
    cell_of: np.ndarray | None = None
    input_shape: tuple[int, int] | None = None
    _input: np.ndarray | None = field(default=None, repr=False)
    _link: float = 0.012
    _stride: int = 1

    @property
    def table(self) -> Plane:
        return self.planes[self.table_index]

    @property
    def n_dropped_invalid(self) -> int:
        """NaN/inf input points (of the whole image for an organised cloud, also the pixels the
        stride skipped: counted on first request, not part of the frame time)."""
        if self._n_dropped_invalid is None:
            self._n_dropped_invalid = _count_invalid(self._input)
        return self._n_dropped_invalid

    def point_labels(self) -> np.ndarray:
        """Instance mask (n_input_points,) int64 in input order, NaN points included: k for the
        k-th object of ``objects``, -1 for no object.

        Every input point takes the label of its voxel cell. For an organised (H, W, 3) cloud
        perceived with ``stride`` s > 1, a pixel skipped by the stride takes the label of the
        nearest of the kept pixels at the corners of its s x s cell when that one lies within the
        clustering tolerance (else -1), so the mask is at full input resolution (row-major pixel
        order).
        """
        if self.input_index is None or self.cell_of is None:
            raise KsError("this result carries no input mapping (built outside perceive)")
        out = np.full(int(self.n_input_points), -1, dtype=np.int64)
        out[self.input_index] = self.cluster_labels[self.cell_of]
        if self._input is None or self.input_shape is None:
            return out
        h, w = self.input_shape
        full = np.asarray(self._input, dtype=np.float64).reshape(h, w, 3)
        s = self._stride
        lab = out.reshape(h, w)
        kept = full[::s, ::s]
        kept_lab = lab[::s, ::s]
        hk, wk = kept_lab.shape
        best_d = np.full((h, w), self._link ** 2)
        filled = np.full((h, w), -1, dtype=np.int64)
        # each skipped pixel looks at the kept pixels at the corners of its s x s cell and takes
        # the label of the nearest one within the clustering tolerance (NaN never matches)
        for dr in (0, 1):
            for dc in (0, 1):
                rows = np.minimum(np.arange(h) // s + dr, hk - 1)
                cols = np.minimum(np.arange(w) // s + dc, wk - 1)
                cand = kept[rows][:, cols]
                d = full - cand
                d *= d
                dist = d.sum(axis=2)
                better = dist < best_d  # False where either point is NaN
                best_d[better] = dist[better]
                filled[better] = kept_lab[rows][:, cols][better]
        filled[::s, ::s] = kept_lab
        return filled.reshape(-1)

    def summary(self) -> dict[str, Any]:
        """The JSON summary of issue 4 (``n_input_points``, ``n_dropped_invalid``, ``planes``, ``objects``, ...)."""
        return {
            "n_input_points": int(self.n_input_points),
            "n_dropped_invalid": int(self.n_dropped_invalid),
            "n_cropped": int(self.n_cropped),
            "n_points_after_voxel": int(len(self.cloud)),
            "table_plane_index": int(self.table_index),
            "up": [float(v) for v in self.up],
            "up_rule": self.up_rule,
            "n_planes_reused": int(self.n_planes_reused),
            "planes": [{"coefficients": [float(v) for v in p.coefficients], "n_inliers": p.n_inliers,
                        "is_table": i == self.table_index} for i, p in enumerate(self.planes)],
            "objects": [o.summary() for o in self.objects],
            "timings_s": {k: float(v) for k, v in self.timings.items()},
            "warnings": list(self.warnings),
        }


def check_rigid(T: np.ndarray, what: str = "extrinsic") -> np.ndarray:
    """Validate a 4 x 4 rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise KsError(f"{what} must be a 4 x 4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise KsError(f"{what} has non-finite entries")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        raise KsError(f"{what} is not a rigid transform: last row is {T[3].tolist()}, expected [0, 0, 0, 1]")
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > 1e-4 or np.linalg.det(R) < 0:
        raise KsError(f"{what} is not a rigid transform: rotation part is not orthonormal with det +1 "
                      f"(max |R^T R - I| = {err:.2g}, det = {np.linalg.det(R):.3g})")
    return T


def _check_classifier(classifier: ClusterClassifier) -> None:
    if classifier.feature_set != FEATURE_SET or tuple(classifier.feature_names) != FEATURE_NAMES:
        raise KsError(f"classifier was trained on feature set '{classifier.feature_set}' "
                      f"({len(classifier.feature_names)} features), this ks computes '{FEATURE_SET}' "
                      f"({len(FEATURE_NAMES)} features); retrain it with ks train-svm")


def _input_points(points: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray, tuple[int, int] | None]:
    """(points (N', 3) float64, their flat input indices, (H, W) or None) of an (N, 3) or an
    organised (H, W, 3) cloud; an organised cloud keeps every ``stride``-th pixel per image axis."""
    arr = np.asarray(points)
    if arr.ndim == 3 and arr.shape[2] == 3:
        h, w = arr.shape[:2]
        if h < 1 or w < 1:
            raise KsError(f"organised cloud has an empty image size {h} x {w}")
        sub = arr[::stride, ::stride] if stride > 1 else arr
        idx = (np.arange(0, h, stride)[:, None] * w + np.arange(0, w, stride)[None, :]).reshape(-1)
        return np.ascontiguousarray(sub, dtype=np.float64).reshape(-1, 3), idx, (h, w)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise KsError(f"expected points of shape (N, 3) or an organised cloud (H, W, 3), got {arr.shape}")
    return np.asarray(arr, dtype=np.float64), np.arange(len(arr)), None


def _plane_seeds(previous: PerceptionResult | None) -> list[tuple[np.ndarray, float]]:
    if previous is None or not previous.planes or len(previous.cloud) == 0:
        return []
    n = len(previous.cloud)
    return [(p.coefficients, p.n_inliers / n) for p in previous.planes]


def _count_invalid(points: np.ndarray) -> int:
    """NaN/inf pixels of a whole organised (H, W, 3) image."""
    arr = np.asarray(points, dtype=np.float64)
    total = arr[:, :, 0] + arr[:, :, 1]
    total += arr[:, :, 2]
    return int(total.size - np.count_nonzero(np.isfinite(total)))


def _pixel_nodes(grid: tuple[int, int], stride: int, input_index: np.ndarray, cell_of: np.ndarray,
                 idx: np.ndarray, n_cells: int) -> np.ndarray:
    """(H', W') node of each pixel of the decimated image for `organised_clusters`: the position in
    ``idx`` of the pixel's voxel cell, -1 for pixels without a return, cropped or not clustered."""
    h, w = grid
    hk, wk = -(-h // stride), -(-w // stride)
    node_of_cell = np.full(n_cells, -1, dtype=np.int64)
    node_of_cell[idx] = np.arange(idx.size)
    out = np.full(hk * wk, -1, dtype=np.int64)
    out[(input_index // w) // stride * wk + (input_index % w) // stride] = node_of_cell[cell_of]
    return out.reshape(hk, wk)


def perceive(
    points: np.ndarray,
    params: PerceptionParams = PerceptionParams(),
    classifier: ClusterClassifier | None = None,
    viewpoint: np.ndarray | None = None,
    *,
    extrinsic: np.ndarray | None = None,
    compute_features: bool | None = None,
    previous: PerceptionResult | None = None,
) -> PerceptionResult:
    """Segment a tabletop cloud into objects with labels and poses.

    Parameters
    ----------
    points : (N, 3) m, or an organised (H, W, 3) cloud (a depth camera's pixel grid, NaN where
        no return), in the robot base frame, or in the sensor frame when ``extrinsic`` is given.
        Non-finite points are dropped and counted. An organised cloud is first decimated in
        image space (every ``params.stride``-th pixel per axis), then follows the same path.
    params : `PerceptionParams`.
    classifier : a fitted `ClusterClassifier`; without one every object is ``unlabelled``.
    viewpoint : (3,) sensor position in the base frame (orients normals, starts the round-object
        fit). Default: the extrinsic's translation, else the frame's origin (the sensor of a
        raw cloud). Pass the camera position for base-frame clouds of a simulated camera.
    extrinsic : (4, 4) camera-to-base transform applied after cropping.
    compute_features : compute feature vectors even without a classifier (for training).
    previous : the result of the previous frame of the same camera (camera-rate use): its planes
        seed this frame's plane peeling and are reused without RANSAC while they still fit
        (`segmentation.peel_planes`, ``seeds``); the first frame (None) searches them by RANSAC.
        ``res.n_planes_reused`` tells how many were reused.

    Returns
    -------
    `PerceptionResult`. Raises `KsError` on an empty cloud or when no supporting plane is found;
    no objects is a valid result with a warning.
    """
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    pts, input_index, grid = _input_points(points, int(params.stride))
    n_input = int(np.prod(grid)) if grid is not None else len(pts)
    total = pts[:, 0] + pts[:, 1]  # NaN and inf propagate through the sum (per column: fast)
    total += pts[:, 2]
    finite = np.isfinite(total)
    del total
    n_invalid = int(len(pts) - np.count_nonzero(finite))
    if n_invalid:
        pts = pts[finite]
        input_index = input_index[finite]
    if grid is not None and int(params.stride) > 1:  # the skipped pixels too: counted on request
        n_invalid = None
    if len(pts) == 0:
        raise KsError("the cloud is empty" if n_input == 0 else f"all {n_input} points are NaN/inf")
    n_cropped = 0
    if params.crop_box is not None:
        keep = crop(pts, params.crop_box)
        n_cropped = int(len(pts) - np.count_nonzero(keep))
        pts = pts[keep]
        input_index = input_index[keep]
    if extrinsic is not None:
        T = check_rigid(extrinsic)
        pts = pts @ T[:3, :3].T + T[:3, 3]
        vp = T[:3, 3].copy() if viewpoint is None else np.asarray(viewpoint, dtype=float)
    else:
        vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=float)
    timings["crop"] = time.perf_counter() - t0
    if len(pts) < 3:
        where = " after the crop box; widen --crop-box" if params.crop_box is not None else " (a plane needs at least 3)"
        raise KsError(f"only {len(pts)} valid points{where}")

    t = time.perf_counter()
    cloud, cell_of = voxel_down_sample(pts, params.voxel_size, return_inverse=True)
    timings["voxel"] = time.perf_counter() - t

    t = time.perf_counter()
    up = None if params.up is None else np.asarray(params.up, dtype=float) / np.linalg.norm(params.up)
    planes = peel_planes(cloud, params.plane_threshold, params.plane_iterations, params.max_planes,
                         params.plane_stop_fraction, params.seed, min_extent=params.plane_min_extent,
                         min_fraction=params.plane_min_fraction, max_sample=params.ransac_sample,
                         connect_radius=params.cluster_tolerance,
                         viewpoint=vp, up=up, probability=params.ransac_probability,
                         seeds=_plane_seeds(previous), seeds_complete=previous is not None)
    if not planes:
        raise KsError("no plane found in the cloud (too few points?)")
    up_rule = "given"
    if up is None:
        up, up_rule = infer_up(planes[0], cloud, vp, params.plane_threshold, params.max_height)
    ti, table = choose_table(planes, cloud, up, params.table_max_tilt_deg, params.plane_min_fraction)
    planes[ti] = table
    n_reused = sum(p.seeded for p in planes)
    timings["planes"] = time.perf_counter() - t

    t = time.perf_counter()
    if params.objects == "all":
        mask = np.ones(len(cloud), dtype=bool)
        for p in planes:
            mask[p.inliers] = False
    else:
        mask = above_table_mask(cloud, table, planes, threshold=params.plane_threshold, max_height=params.max_height,
                                table_points=cloud[table.inliers] if params.hull_filter else None)
    idx = np.flatnonzero(mask)
    timings["filter"] = time.perf_counter() - t

    t = time.perf_counter()
    if grid is not None:  # organised: components over the pixel grid + Eq. 5's merge between them
        lab = organised_clusters(cloud[idx], _pixel_nodes(grid, int(params.stride), input_index, cell_of, idx,
                                                          len(cloud)),
                                 params.cluster_tolerance, params.min_cluster_size, params.max_cluster_size)
    else:
        lab = euclidean_clusters(cloud[idx], params.cluster_tolerance, params.min_cluster_size,
                                 params.max_cluster_size)
    timings["cluster"] = time.perf_counter() - t
    t = time.perf_counter()
    if params.split and lab.size:
        lab = split_clusters_two_grids(cloud[idx], lab, vp, cell=params.split_cell,
                             concavity_tolerance_deg=params.concavity_tolerance_deg,
                             smoothness_deg=params.smoothness_deg,
                             min_size=params.min_cluster_size, table=table.coefficients)
    timings["split"] = time.perf_counter() - t
    cluster_labels = np.full(len(cloud), -1, dtype=np.int64)
    cluster_labels[idx] = lab
    n_clusters = int(lab.max()) + 1 if lab.size else 0

    want_features = classifier is not None if compute_features is None else (compute_features or classifier is not None)
    if classifier is not None:
        _check_classifier(classifier)
    t = time.perf_counter()
    by_cluster = np.argsort(lab, kind="stable")  # one sort instead of a mask over the cloud per cluster
    bounds = np.searchsorted(lab[by_cluster], np.arange(n_clusters + 1))
    members = [cloud[idx[by_cluster[bounds[k]:bounds[k + 1]]]] for k in range(n_clusters)]
    feats = [cluster_features(m, table.coefficients, vp, normal_radius=params.normal_radius,
                              fpfh_radius=params.fpfh_radius, fpfh_voxel=params.fpfh_voxel,
                              fpfh_max_points=params.fpfh_max_points, stats_max_points=params.stats_max_points)
             for m in members] if want_features else []
    timings["features"] = time.perf_counter() - t

    t = time.perf_counter()
    labels = [UNLABELLED] * n_clusters
    conf = np.full(n_clusters, np.nan)
    probs: list[dict[str, float]] = [{} for _ in range(n_clusters)]
    if classifier is not None and n_clusters:
        X = np.asarray(feats)
        labels, conf = classifier.predict(X, params.min_confidence)
        P = classifier.predict_proba(X)
        probs = [{str(c): float(p) for c, p in zip(classifier.classes_, row)} for row in P]
    timings["classify"] = time.perf_counter() - t

    t = time.perf_counter()
    objects = []
    for k, m in enumerate(members):
        pose = estimate_pose(m, table.coefficients, vp, labels[k], _prior_radius(labels[k]))
        objects.append(PerceivedObject(
            label=labels[k], confidence=float(conf[k]), n_points=len(m), centroid=pose.centroid,
            centroid_raw=pose.centroid_raw, orientation_wxyz=pose.orientation_wxyz, extent=pose.extent,
            points=m, rotation=pose.rotation, prior=pose.prior, correction=pose.correction,
            radius=pose.radius, features=feats[k] if want_features else None, probabilities=probs[k]))
    timings["pose"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    warnings = [] if objects else ["no objects found on the supporting plane"]
    return PerceptionResult(planes=planes, table_index=ti, objects=objects, cloud=cloud,
                            cluster_labels=cluster_labels, viewpoint=vp, up=up, up_rule=up_rule, n_input_points=n_input,
                            _n_dropped_invalid=n_invalid, n_cropped=n_cropped, timings=timings, warnings=warnings,
                            input_index=input_index, cell_of=cell_of, input_shape=grid,
                            _input=points if grid is not None and int(params.stride) > 1 else None,
                            _link=params.cluster_tolerance, _stride=int(params.stride), n_planes_reused=n_reused)


def _prior_radius(label: str) -> float | None:
    from ks_cli.world.catalogue import CATALOGUE

    spec = CATALOGUE.get(label)
    return None if spec is None else float(np.mean(spec.half_extents))


# ----------------------------------------------------------------------------- simulated ground truth


def match_clusters(result: PerceptionResult, scene_points: np.ndarray, scene_instance: np.ndarray,
                   min_purity: float = 0.8) -> list[int]:
    """Ground-truth instance of each perceived object (majority of its points' nearest scene
    points; -1 when the majority is below ``min_purity`` or is not an object)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(scene_points, dtype=np.float64))
    out = []
    for obj in result.objects:
        _, nn = tree.query(obj.points, k=1)
        inst = np.asarray(scene_instance)[nn]
        vals, counts = np.unique(inst, return_counts=True)
        k = int(np.argmax(counts))
        out.append(int(vals[k]) if vals[k] >= 0 and counts[k] >= min_purity * len(inst) else -1)
    return out


def training_samples(scenes: Sequence[Any], params: PerceptionParams = PerceptionParams(),
                     progress=None) -> tuple[np.ndarray, list[str], list[tuple[int, int]]]:
    """Labelled feature vectors from scenes with per-point ground truth.

    Each scene (``points``, ``instance``, ``labels``, ``camera_pose``; a `RenderedScene` or the
    same fields read from a dataset) goes through the pipeline; each cluster whose points are
    mostly one object becomes a sample labelled with that object's class.

    Returns
    -------
    X : (n_samples, n_features); y : labels; where : (scene index, object index) of each sample.
    """
    X, y, where = [], [], []
    for s, sc in enumerate(scenes):
        res = perceive(sc.points, params, None, viewpoint=sc.camera_pose[:3, 3], compute_features=True)
        for obj, inst in zip(res.objects, match_clusters(res, sc.points, sc.instance)):
            if inst >= 0:
                X.append(obj.features)
                y.append(sc.labels[inst])
                where.append((s, inst))
        if progress is not None:
            progress(s)
    return (np.asarray(X) if X else np.zeros((0, len(FEATURE_NAMES)))), y, where


def evaluate_scenes(scenes: Sequence[Any], classifier: ClusterClassifier | None,
                    params: PerceptionParams = PerceptionParams()) -> dict[str, Any]:
    """Detection, classification and centroid accuracy on scenes with ground truth.

    Every ground-truth object counts: one that no cluster matches is a miss (predicted
    ``missed``). Returns a dict with ``accuracy`` / ``confusion`` (all objects and unoccluded
    ones), per-object ``centroid_error`` / ``centroid_raw_error`` (m) and the class list.
    """
    classes = sorted({lab for sc in scenes for lab in sc.labels})
    rows = []
    for s, sc in enumerate(scenes):
        res = perceive(sc.points, params, classifier, viewpoint=sc.camera_pose[:3, 3])
        match = match_clusters(res, sc.points, sc.instance)
        found: dict[int, PerceivedObject] = {}
        for obj, inst in zip(res.objects, match):
            if inst >= 0 and (inst not in found or obj.n_points > found[inst].n_points):
                found[inst] = obj
        for k, lab in enumerate(sc.labels):
            obj = found.get(k)
            rows.append({
                "scene": s, "object": k, "label": lab, "unoccluded": bool(sc.unoccluded[k]),
                "predicted": obj.label if obj is not None else "missed",
                "centroid_error": float(np.linalg.norm(obj.centroid - sc.positions[k])) if obj else float("nan"),
                "centroid_raw_error": float(np.linalg.norm(obj.centroid_raw - sc.positions[k])) if obj else float("nan"),
            })
    def _acc(sel):
        return float(np.mean([r["label"] == r["predicted"] for r in sel])) if sel else float("nan")
    unocc = [r for r in rows if r["unoccluded"]]
    return {
        "classes": classes,
        "rows": rows,
        "n_objects": len(rows),
        "n_unoccluded": len(unocc),
        "accuracy": _acc(rows),
        "accuracy_unoccluded": _acc(unocc),
        "confusion": confusion_matrix([r["label"] for r in rows], [r["predicted"] for r in rows], classes),
        "confusion_unoccluded": confusion_matrix([r["label"] for r in unocc], [r["predicted"] for r in unocc], classes),
        "centroid_error_unoccluded": np.array([r["centroid_error"] for r in unocc]),
        "centroid_raw_error_unoccluded": np.array([r["centroid_raw_error"] for r in unocc]),
    }
