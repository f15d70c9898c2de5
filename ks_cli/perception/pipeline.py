"""The perception pipeline (paper Section II-B, Algorithm 1 lines 7-12) as one library call.

``perceive(points, params, classifier, viewpoint)``: crop -> voxel grid -> RANSAC plane peeling
with least-squares refit -> table choice -> removal of plane inliers and of everything not
standing on the table -> Euclidean clustering (Eq. 5; over the pixel grid for organised clouds)
-> splitting at concave creases (over image tiles for organised clouds) -> features -> RBF-SVM
label -> shape-prior corrected pose, every stage timed. Pure: numpy in, `PerceptionResult` out.

The parameters are `params.PerceptionParams`, the result types `result`; scenes with ground
truth (training samples, held-out evaluation) are `evaluation`.
"""

from __future__ import annotations

import time

import numpy as np

from ks_cli.errors import KsError
from ks_cli.perception.classifier import UNLABELLED, ClusterClassifier
from ks_cli.perception.clustering import euclidean_clusters
from ks_cli.perception.containers import keep_whole_clusters
from ks_cli.perception.features import FEATURE_NAMES, FEATURE_SET, cluster_features
from ks_cli.perception.graph import group_by_label
from ks_cli.perception.grid_clustering import organised_clusters
from ks_cli.perception.grid_splitting import metric_tiles, pixel_pitch, split_organised
from ks_cli.perception.params import OBJECT_RULES, PerceptionParams
from ks_cli.perception.pose import estimate_poses
from ks_cli.perception.result import PerceivedObject, PerceptionResult
from ks_cli.perception.segmentation import peel_planes
from ks_cli.perception.splitting import split_clusters_two_grids
from ks_cli.perception.support import above_table_mask, choose_table, in_view_contact, infer_up, table_hull
from ks_cli.perception.support_chain import DROPPED, NOT_SEEN, spread_index, support_packed
from ks_cli.perception.temporal import cell_keys, kept_poses, remember, split_reusing
from ks_cli.perception.voxel import crop, valid_pixels, voxel_down_sample

__all__ = ["OBJECT_RULES", "PerceivedObject", "PerceptionParams", "PerceptionResult", "check_rigid", "perceive"]

_MOVED_TO_EVALUATION = ("match_clusters", "training_samples", "evaluate_scenes")


def __getattr__(name: str):
    """``pipeline.training_samples`` & co. still resolve (they live in `evaluation`, which imports
    this module, so they are looked up on first use instead of imported here)."""
    if name in _MOVED_TO_EVALUATION:
        from ks_cli.perception import evaluation

        return getattr(evaluation, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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


def _input_points(points: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray, tuple[int, int] | None, int]:
    """(finite points (N', 3) float64, their flat input indices, (H, W) or None, the points looked
    at) of an (N, 3) or an organised (H, W, 3) cloud; an organised cloud keeps every
    ``stride``-th pixel per image axis (`voxel.valid_pixels`)."""
    arr = np.asarray(points)
    if arr.ndim == 3 and arr.shape[2] == 3:
        h, w = arr.shape[:2]
        if h < 1 or w < 1:
            raise KsError(f"organised cloud has an empty image size {h} x {w}")
        pts, idx = valid_pixels(_float_array(arr), stride)
        return pts, idx, (h, w), (-(-h // stride)) * (-(-w // stride))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise KsError(f"expected points of shape (N, 3) or an organised cloud (H, W, 3), got {arr.shape}")
    pts, idx = valid_pixels(_float_array(arr).reshape(1, -1, 3), 1)
    return pts, idx, None, len(arr)


def _float_array(arr: np.ndarray) -> np.ndarray:
    """C-contiguous float32 or float64 (what `voxel.valid_pixels` is compiled for)."""
    return np.ascontiguousarray(arr, dtype=arr.dtype if arr.dtype in (np.float32, np.float64) else np.float64)


def _plane_seeds(previous: PerceptionResult | None) -> list[tuple[np.ndarray, float]]:
    if previous is None or not previous.planes or len(previous.cloud) == 0:
        return []
    n = len(previous.cloud)
    return [(p.coefficients, p.n_inliers / n) for p in previous.planes]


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
    decimated: bool = False,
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
        ``res.n_planes_reused`` tells how many were reused. With ``params.reuse_split`` (the
        default) the Euclidean clusters that did not change keep the previous frame's split
        (`temporal.reuse_split`) and only the others are split again; ``res.n_splits_reused``
        tells how many. A carried-over object that did not move keeps its pose (`_kept_poses`,
        ``res.n_poses_reused``).
    decimated : the organised ``points`` are already the grid of every ``params.stride``-th pixel
        per axis of the sensor's image (a camera that casts only those pixels,
        `ks_cli.sim.camera.DepthCamera.organised_points`), (ceil(H / stride), ceil(W / stride), 3).
        Its pixels are read as the kept ones, each standing for ``stride**2`` of the sensor's: the
        result equals that of the full image with the other pixels NaN, but for the input counts
        and indices (``n_input_points``, ``input_index``, ``point_labels()``), which refer to the
        given grid.

    Returns
    -------
    `PerceptionResult`. Raises `KsError` on an empty cloud or when no supporting plane is found;
    no objects is a valid result with a warning.
    """
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    stride = int(params.stride)
    step = 1 if decimated else stride   # the input's pixels per kept pixel, along each image axis
    pts, input_index, grid, n_seen = _input_points(points, step)
    n_input = int(np.prod(grid)) if grid is not None else n_seen
    # organised: the angle between neighbouring rays of the decimated grid (pixel footprints in m)
    alpha = float("nan")
    if grid is not None:
        origin = np.zeros(3) if extrinsic is not None or viewpoint is None else np.asarray(viewpoint, dtype=float)
        alpha = pixel_pitch(_float_array(np.asarray(points)), origin, stride=step)
    n_invalid = n_seen - len(pts)
    if grid is not None and step > 1:  # the skipped pixels too: counted on request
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
    # what each voxel node counts for the cluster sizes: the input points it stands for (a kept
    # pixel of a strided organised cloud stands for stride^2 pixels)
    weight = np.bincount(cell_of, minlength=len(cloud)).astype(np.float64)
    if grid is not None and stride > 1:
        weight *= stride * stride
    timings["voxel"] = time.perf_counter() - t

    t = time.perf_counter()
    up = None if params.up is None else np.asarray(params.up, dtype=float) / np.linalg.norm(params.up)
    planes = peel_planes(cloud, params.plane_threshold, params.plane_iterations, params.max_planes,
                         params.plane_stop_fraction, params.seed, min_extent=params.plane_min_extent,
                         min_fraction=params.plane_min_fraction, max_sample=params.ransac_sample,
                         connect_radius=params.cluster_tolerance,
                         viewpoint=vp, up=up, probability=params.ransac_probability,
                         seeds=_plane_seeds(previous), seeds_complete=previous is not None,
                         object_layer=(params.max_height, params.table_max_tilt_deg))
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
        mask = above_table_mask(cloud, table, planes, threshold=params.plane_threshold, max_height=params.max_height)
    idx = np.flatnonzero(mask)
    pts_c, w_c = cloud[idx], weight[idx]
    timings["filter"] = time.perf_counter() - t

    t = time.perf_counter()
    pixel_node, footprint = None, None
    if grid is not None:  # organised: components over the pixel grid + Eq. 5's merge between them
        pixel_node = _pixel_nodes(grid, step, input_index, cell_of, idx, len(cloud))
        if np.isfinite(alpha) and alpha > 0:  # each node's pixel footprint (m): range x angle
            d = pts_c - vp
            footprint = alpha * np.sqrt(np.einsum("ij,ij->i", d, d))
        lab = organised_clusters(pts_c, pixel_node, params.cluster_tolerance, params.min_cluster_size,
                                 params.max_cluster_size, weights=w_c,
                                 reach=None if footprint is None else params.reach_pixels * footprint)
    else:
        lab = euclidean_clusters(pts_c, params.cluster_tolerance, params.min_cluster_size, params.max_cluster_size,
                                 weights=w_c)
    timings["cluster"] = time.perf_counter() - t
    t = time.perf_counter()
    memory, n_split_reused, carried, keys = None, 0, {}, None
    euclid = lab
    if params.split and lab.size:
        def split(labels: np.ndarray) -> np.ndarray:  # labels of all of pts_c, -1 = not split
            kw = dict(concavity_tolerance_deg=params.concavity_tolerance_deg, smoothness_deg=params.smoothness_deg,
                      min_size=params.min_piece_size, table=table.coefficients, weights=w_c)
            if pixel_node is not None and footprint is not None and params.tile_size > 0:  # organised: image tiles
                out = split_organised(pts_c, labels, pixel_node, vp, margin=params.split_cell,
                                      tile=metric_tiles(labels, footprint, params.tile_size), **kw)
            else:
                out = split_clusters_two_grids(pts_c, labels, vp, cell=params.split_cell, **kw)
            return keep_whole_clusters(labels, out, w_c)

        prev_mem = getattr(previous, "split_memory", None) if params.reuse_split else None
        # the memory is keyed by voxel cells: without a voxel grid (voxel_size 0) there is none
        keys = cell_keys(pts_c, params.voxel_size) if params.voxel_size > 0 else None
        if prev_mem is not None and keys is not None and prev_mem.voxel == float(params.voxel_size):
            lab, n_split_reused, carried = split_reusing(pts_c, euclid, prev_mem, split, params.min_piece_size,
                                                         keys, w_c)
        else:
            lab = split(euclid)
    timings["split"] = time.perf_counter() - t

    t = time.perf_counter()
    n_pieces = int(lab.max()) + 1 if lab.size else 0
    order, start = group_by_label(lab, n_pieces)   # the points of each object, in point order
    packed = pts_c[order]
    packed_h = packed @ table.normal + table.coefficients[3]
    border = None
    if pixel_node is not None:  # objects cut by the image border or touching another one in the image
        border = in_view_contact(pixel_node, lab, n_pieces)
    hull = table_hull(cloud[table.inliers[::max(1, table.inliers.size // 4000)]], table.normal) \
        if params.hull_filter else None
    support = support_packed(packed, packed_h, start, gap=params.support_gap, threshold=params.plane_threshold,
                             hull=hull, hull_margin=params.cluster_tolerance, on_border=border, viewpoint=vp,
                             up=table.normal, link=params.cluster_tolerance,
                             background=cloud[table.inliers[spread_index(table.inliers.size, 5000)]])
    if params.objects == "all":
        support[support == DROPPED] = NOT_SEEN
    keep_obj = np.flatnonzero(support != DROPPED)
    new_index = np.full(n_pieces + 1, -1, dtype=np.int64)   # the last slot maps -1 to -1
    new_index[keep_obj] = np.arange(keep_obj.size)
    lab = new_index[lab]
    members = [packed[start[k]:start[k + 1]] for k in keep_obj]   # views of one array
    support = np.where(support[keep_obj] >= 0, new_index[np.maximum(support[keep_obj], 0)], support[keep_obj])
    carried = {int(new_index[k]): j for k, j in carried.items() if new_index[k] >= 0}
    if params.split and euclid.size and keys is not None:
        memory = remember(pts_c, euclid, lab, params.voxel_size, keys)
    cluster_labels = np.full(len(cloud), -1, dtype=np.int64)
    cluster_labels[idx] = lab
    n_clusters = len(members)
    timings["support"] = time.perf_counter() - t

    want_features = classifier is not None if compute_features is None else (compute_features or classifier is not None)
    if classifier is not None:
        _check_classifier(classifier)
    t = time.perf_counter()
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
    kept = kept_poses(carried, previous, members, list(labels))
    todo = [k for k in range(n_clusters) if k not in kept]
    fresh_poses = estimate_poses([members[k] for k in todo], table.coefficients, vp, [labels[k] for k in todo],
                                 [_prior_radius(labels[k]) for k in todo])
    poses = dict(zip(todo, fresh_poses))
    poses.update(kept)
    for k, m in enumerate(members):
        pose = poses[k]
        objects.append(PerceivedObject(
            label=labels[k], confidence=float(conf[k]), n_points=len(m), centroid=pose.centroid,
            centroid_raw=pose.centroid_raw, orientation_wxyz=pose.orientation_wxyz, extent=pose.extent,
            points=m, rotation=pose.rotation, prior=pose.prior, correction=pose.correction,
            radius=pose.radius, features=feats[k] if want_features else None, probabilities=probs[k],
            support=int(support[k])))
    timings["pose"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    warnings = [] if objects else ["no objects found on the supporting plane"]
    return PerceptionResult(planes=planes, table_index=ti, objects=objects, cloud=cloud,
                            cluster_labels=cluster_labels, viewpoint=vp, up=up, up_rule=up_rule, n_input_points=n_input,
                            _n_dropped_invalid=n_invalid, n_cropped=n_cropped, timings=timings, warnings=warnings,
                            input_index=input_index, cell_of=cell_of, input_shape=grid,
                            _input=points if grid is not None and step > 1 else None,
                            _link=params.cluster_tolerance, _stride=step, n_planes_reused=n_reused,
                            split_memory=memory, n_splits_reused=n_split_reused, n_poses_reused=len(kept))


def _prior_radius(label: str) -> float | None:
    from ks_cli.world.catalogue import CATALOGUE

    spec = CATALOGUE.get(label)
    return None if spec is None else float(np.mean(spec.half_extents))


# ----------------------------------------------------------------------------- simulated ground truth


