"""``ks simulate-scenes``, ``ks train-svm`` and ``ks perceive``: thin commands over `ks_cli.perception`."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np
import typer

from ks_cli.commands._common import (
    console,
    force_option,
    json_option,
    out_option,
    print_json,
    resume_option,
    scheduler_option,
    seed_option,
    unit_pool,
)
from ks_cli.errors import KsError

# ----------------------------------------------------------------------------- shared perception options
# (defined once, used by train-svm and perceive; defaults = PerceptionParams())

_VOXEL = typer.Option(0.004, "--voxel-size", help="Voxel grid cell in metres (0 = no down-sampling).", min=0.0)
_CROP = typer.Option(None, "--crop-box", metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
                     help="Keep only points inside this box (metres, in the cloud's own frame, before --extrinsic).")
_PLANE_THR = typer.Option(0.007, "--plane-threshold", help="RANSAC plane inlier distance in metres; points lower "
                          "than this above the table are removed too.", min=0.0)
_PLANE_IT = typer.Option(200, "--plane-iterations", help="RANSAC iterations per plane.", min=1)
_RANSAC_SAMPLE = typer.Option(2000, "--ransac-sample", help="RANSAC scores hypotheses on this many random points "
                              "(0 = all); inliers are then taken from the whole cloud.", min=0)
_MAX_PLANES = typer.Option(3, "--max-planes", help="Peel off up to N planes, largest first (table, floor, walls).", min=1)
_STOP_FRAC = typer.Option(0.2, "--plane-stop-fraction", help="Stop peeling planes when fewer than this fraction "
                          "of the points remain.", min=0.0, max=1.0)
_MIN_EXTENT = typer.Option(0.25, "--plane-min-extent", help="Metres: a further plane must span at least this along "
                           "both in-plane axes (smaller ones are object faces: peeling stops).", min=0.0)
_MIN_FRAC = typer.Option(0.05, "--plane-min-fraction", help="The supporting plane must hold at least this fraction "
                         "of the (down-sampled) points.", min=0.0, max=1.0)
_UP = typer.Option("auto", "--up", metavar="auto|X,Y,Z", help="Up axis of the base frame. 'auto': +z of the base "
                   "frame when --extrinsic is given, otherwise the normal of the dominant plane (facing the sensor).")
_TILT = typer.Option(25.0, "--table-max-tilt", help="Degrees: the table's normal lies within this of the up axis.")
_MAX_H = typer.Option(0.5, "--max-height", help="Metres: points higher than this above the table are dropped.")
_HULL = typer.Option(True, "--hull/--no-hull", help="Keep only points above the convex hull of the table's inliers "
                     "(PCL's polygonal prism).")
_TOL = typer.Option(0.012, "--cluster-tolerance", help="Euclidean clustering radius eps in metres (Eq. 5).", min=0.0)
_MIN_CL = typer.Option(15, "--min-cluster-size", help="Minimum points per cluster (Eq. 5's M_np).", min=1)
_MAX_CL = typer.Option(50000, "--max-cluster-size", help="Maximum points per cluster (larger ones are dropped).", min=1)

_SPLIT = typer.Option(True, "--split/--no-split", help="Split touching and stacked objects at concave creases "
                      "(LCCP-style convexity merging of patches) after the Euclidean clustering.")
_SPLIT_CELL = typer.Option(0.01, "--split-cell", min=0.001, max=0.2, help="Metres: patch size of the splitting.")
_CONCAVITY = typer.Option(10.0, "--concavity-tolerance", min=0.0, max=89.9,
                          help="Degrees: concave links between patches flatter than this are not cuts.")
_SMOOTH = typer.Option(13.0, "--smoothness", min=0.1, max=89.9, help="Degrees: neighbouring patches whose normals "
                       "differ by less than this form one smooth facet before the convexity merge.")


def _floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise KsError(f"{flag}: expected {n} comma-separated numbers, got '{text}'") from None
    if len(vals) != n or not all(np.isfinite(vals)):
        raise KsError(f"{flag}: expected {n} comma-separated finite numbers, got '{text}'")
    return vals


def _params(voxel_size, crop_box, plane_threshold, plane_iterations, ransac_sample, max_planes, plane_stop_fraction,
            plane_min_extent, plane_min_fraction, up, table_max_tilt, max_height, hull, cluster_tolerance,
            min_cluster_size, max_cluster_size, seed, min_confidence=0.5, extrinsic_given=False):
    from ks_cli.perception.pipeline import PerceptionParams

    box = None
    if crop_box:
        box = _floats(crop_box, 6, "--crop-box")
        if not all(box[i] < box[i + 3] for i in range(3)):
            raise KsError(f"--crop-box: each minimum must be below its maximum, got {crop_box}")
    if up is None or up == "auto":
        up_axis = (0.0, 0.0, 1.0) if extrinsic_given else None
    else:
        up_axis = _floats(up, 3, "--up")
        if np.linalg.norm(up_axis) == 0:
            raise KsError("--up: the up axis must not be zero")
    if min_cluster_size > max_cluster_size:
        raise KsError(f"--min-cluster-size {min_cluster_size} exceeds --max-cluster-size {max_cluster_size}")
    return PerceptionParams(
        voxel_size=voxel_size, crop_box=box, plane_threshold=plane_threshold, plane_iterations=plane_iterations,
        ransac_sample=ransac_sample, max_planes=max_planes, plane_stop_fraction=plane_stop_fraction,
        plane_min_extent=plane_min_extent, plane_min_fraction=plane_min_fraction, up=up_axis,
        table_max_tilt_deg=table_max_tilt, max_height=max_height, hull_filter=hull,
        cluster_tolerance=cluster_tolerance, min_cluster_size=min_cluster_size, max_cluster_size=max_cluster_size,
        min_confidence=min_confidence, seed=seed)


def _progress():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    console=console, transient=True)


def _confusion_table(title: str, classes: list[str], m: np.ndarray, extra: str = "other"):
    from rich.table import Table

    t = Table(title=title)
    t.add_column("true \\ predicted")
    for c in classes:
        t.add_column(c, justify="right")
    if m.shape[1] > len(classes):
        t.add_column(extra, justify="right")
    for i, c in enumerate(classes):
        t.add_row(c, *[str(int(v)) for v in m[i]])
    return t


# ----------------------------------------------------------------------------- simulate-scenes


def simulate_scenes_cmd(
    n: int = typer.Option(20, "--n", help="Number of scenes.", min=1),
    seed: int = seed_option(0),
    out: Path = out_option("dataset.h5", "Output cloud_dataset artifact (HDF5)."),
    force: bool = force_option(),
    as_json: bool = json_option(),
    objects: str = typer.Option("egg,egg_tray,ketchup,plate,grape,bowl,cube,cylinder,sphere", "--objects",
                                help="Comma-separated catalogue objects to draw from."),
    min_objects: int = typer.Option(3, "--min-objects", min=1, help="Fewest objects per scene."),
    max_objects: int = typer.Option(6, "--max-objects", min=1, help="Most objects per scene."),
    noise: bool = typer.Option(True, "--noise/--no-noise", help="RealSense-like depth noise and dropout."),
    resolution: float = typer.Option(1.0, "--resolution", min=0.05, max=2.0,
                                     help="Image size as a fraction of 640 x 480 (same field of view)."),
    thin: bool = typer.Option(False, "--thin/--full", help="Store small files: no floor, objects and the table "
                              "near them thinned to one point per --thin-voxel cell, the rest of the table per "
                              "--thin-far-voxel cell, coordinates quantised to 0.1 mm."),
    thin_voxel: float = typer.Option(0.004, "--thin-voxel", min=0.0, help="Metres: thinning cell of objects and "
                                     "nearby table with --thin (use the --voxel-size of training)."),
    thin_far_voxel: float = typer.Option(0.008, "--thin-far-voxel", min=0.0,
                                         help="Metres: thinning cell of the table away from objects with --thin."),
    table_margin: float = typer.Option(0.03, "--table-margin", min=0.0,
                                       help="Metres of table around each object thinned like the objects with --thin."),
    workers: int = typer.Option(1, "--workers", help="Parallel processes rendering scenes (joblib). Default: 1."),
    scheduler: Optional[str] = scheduler_option(),
    resume: bool = resume_option(),
) -> None:
    """Render randomised tabletop scenes with the ray-cast depth camera and store the labelled clouds.

    Each scene: 3-6 random catalogue objects at random poses on the table, a jittered camera
    pose, per-point ground-truth instance ids and the objects' true poses (kind cloud_dataset).
    """
    from ks_cli.artifacts import check_output
    from ks_cli.io.cloud_dataset import write_cloud_dataset
    from ks_cli.sim.scenes import SceneConfig, simulate_scene, thin_scene
    from ks_cli.world.camera import DepthNoise, Intrinsics
    from ks_cli.world.catalogue import CATALOGUE

    check_output(out, force)
    names = tuple(s.strip() for s in objects.split(",") if s.strip())
    unknown = [s for s in names if s not in CATALOGUE]
    if unknown or not names:
        raise KsError(f"--objects: unknown objects {unknown}; choose from {sorted(CATALOGUE)}")
    if min_objects > max_objects:
        raise KsError(f"--min-objects {min_objects} exceeds --max-objects {max_objects}")
    cfg = SceneConfig(objects=names, n_objects=(min_objects, max_objects),
                      intrinsics=Intrinsics().scaled(resolution) if resolution != 1.0 else Intrinsics(),
                      noise=DepthNoise() if noise else DepthNoise.none())
    from ks_cli.io.cloud_dataset import read_scene_unit, write_scene_unit
    from ks_cli.parallel import Codec, discard_checkpoint

    pool = unit_pool(workers=workers, scheduler=scheduler, out=out, resume=resume, json_out=as_json,
                     description="rendering scenes")
    fingerprint = {"stage": "simulate-scenes", "seed": seed, "scene": cfg.to_dict()}
    scenes = pool.map(simulate_scene, range(n), shared={"seed": seed, "config": cfg}, fingerprint=fingerprint,
                      codec=Codec(save=write_scene_unit, load=read_scene_unit))
    if thin:
        scenes = [thin_scene(s, thin_voxel, table_margin, seed=seed, far_voxel=thin_far_voxel) for s in scenes]
    config = {"scene": cfg.to_dict(), "n": n, "thin": thin, "thin_voxel": thin_voxel, "thin_far_voxel": thin_far_voxel, "table_margin": table_margin}
    write_cloud_dataset(out, scenes, config=config, seed=seed, force=force, quantum=1e-4 if thin else None)
    discard_checkpoint(pool.checkpoint)
    counts: dict[str, int] = {}
    for s in scenes:
        for lab in s.labels:
            counts[lab] = counts.get(lab, 0) + 1
    summary = {"out": str(out), "n_scenes": n, "n_points": int(sum(len(s.points) for s in scenes)),
               "objects_per_class": counts, "seed": seed}
    if as_json:
        print_json(summary)
    else:
        console.print(f"wrote {out}: {n} scenes, {summary['n_points']} points, objects {counts}")


# ----------------------------------------------------------------------------- train-svm


def train_svm_cmd(
    dataset: Path = typer.Argument(..., help="A cloud_dataset artifact (ks simulate-scenes) or a folder of "
                                   "per-label cluster files LABEL/*.pcd|ply|npy|xyz (base frame, z up, metres)."),
    out: Path = out_option("classifier.h5", "Output classifier artifact (HDF5)."),
    force: bool = force_option(),
    as_json: bool = json_option(),
    seed: int = seed_option(0),
    cv: int = typer.Option(5, "--cv", min=2, help="Folds of the stratified cross-validation choosing C and gamma."),
    viewpoint: str = typer.Option("0.12,0,1.30", "--viewpoint", metavar="X,Y,Z",
                                  help="Folder input only: sensor position (m) the clusters were seen from."),
    voxel_size: float = _VOXEL, crop_box: Optional[str] = _CROP, plane_threshold: float = _PLANE_THR,
    plane_iterations: int = _PLANE_IT, ransac_sample: int = _RANSAC_SAMPLE, max_planes: int = _MAX_PLANES,
    plane_stop_fraction: float = _STOP_FRAC, plane_min_extent: float = _MIN_EXTENT,
    plane_min_fraction: float = _MIN_FRAC, up: str = _UP, table_max_tilt: float = _TILT,
    max_height: float = _MAX_H, hull: bool = _HULL, cluster_tolerance: float = _TOL,
    min_cluster_size: int = _MIN_CL, max_cluster_size: int = _MAX_CL,
    split: bool = _SPLIT, split_cell: float = _SPLIT_CELL, concavity_tolerance: float = _CONCAVITY,
    smoothness: float = _SMOOTH,
) -> None:
    """Train the RBF-SVM object classifier (C, gamma by stratified cross-validation).

    A dataset's scenes go through the same segmentation as ks perceive (the perception options
    below); each cluster that is mostly one ground-truth object becomes a training sample.
    Prints the cross-validated accuracy and confusion matrix; stores the model as parameters.
    """
    from dataclasses import replace

    from ks_cli.artifacts import check_output, input_record
    from ks_cli.io.classifier import save_classifier
    from ks_cli.perception.classifier import ClusterClassifier
    from ks_cli.perception.features import FEATURE_NAMES, FEATURE_SET, cluster_features
    from ks_cli.perception.io import read_label_folder
    from ks_cli.perception.pipeline import training_samples

    check_output(out, force)
    # the dataset's clouds are in the base frame: up is +z unless given
    params = _params(voxel_size, crop_box, plane_threshold, plane_iterations, ransac_sample, max_planes,
                     plane_stop_fraction, plane_min_extent, plane_min_fraction, up, table_max_tilt, max_height,
                     hull, cluster_tolerance, min_cluster_size, max_cluster_size, seed, extrinsic_given=True)
    # the training clusters are made as the run-time ones: the same splitting
    params = replace(params, split=split, split_cell=split_cell, concavity_tolerance_deg=concavity_tolerance,
                     smoothness_deg=smoothness)
    if not dataset.exists():
        raise KsError("no such dataset file or folder", dataset)
    if dataset.is_dir():
        vp = np.asarray(_floats(viewpoint, 3, "--viewpoint"))
        items = read_label_folder(dataset)
        X, y = [], []
        for label, pts, _ in items:
            if len(pts) < 5:
                continue
            table = np.array([0.0, 0.0, 1.0, -(pts[:, 2].min() - params.plane_threshold)])
            X.append(cluster_features(pts, table, vp, normal_radius=params.normal_radius,
                                      fpfh_radius=params.fpfh_radius, fpfh_voxel=params.fpfh_voxel))
            y.append(label)
        X = np.asarray(X)
        source = "folder"
    else:
        from ks_cli.io.cloud_dataset import read_cloud_dataset

        scenes = read_cloud_dataset(dataset)
        with _progress() as prog:
            task = prog.add_task("extracting clusters", total=len(scenes))
            X, y, _ = training_samples(scenes, params, progress=lambda i: prog.advance(task))
        source = "cloud_dataset"
    if len(y) == 0:
        raise KsError("no training clusters found (check the perception options)", dataset)
    clf = ClusterClassifier(cv=cv, random_state=seed, feature_names=FEATURE_NAMES, feature_set=FEATURE_SET)
    try:
        clf.fit(X, y)
    except ValueError as exc:
        raise KsError(str(exc), dataset) from None
    config = {"perception": params.to_dict(), "cv": cv, "source": source, "C_grid": list(clf.C_grid),
              "gamma_grid": [str(g) for g in clf.gamma_grid]}
    save_classifier(out, clf, X=X, y=y, config=config, inputs=[input_record(dataset)], seed=seed, force=force)
    classes = [str(c) for c in clf.classes_]
    counts = {c: int(sum(1 for v in y if v == c)) for c in classes}
    summary = {"out": str(out), "n_samples": len(y), "samples_per_class": counts, "classes": classes,
               "cv_accuracy": clf.cv_accuracy_, "best_params": {k: float(v) if not isinstance(v, str) else v
                                                                for k, v in clf.best_params_.items()},
               "confusion_matrix": clf.cv_confusion_[:, :len(classes)].tolist()}
    if as_json:
        print_json(summary)
    else:
        console.print(_confusion_table("cross-validated confusion matrix", classes, clf.cv_confusion_[:, :len(classes)]))
        console.print(f"wrote {out}: {len(y)} samples, {len(classes)} classes, cross-validated accuracy "
                      f"{clf.cv_accuracy_:.3f} (C={clf.best_params_['C']}, gamma={clf.best_params_['gamma']})")


# ----------------------------------------------------------------------------- perceive


def perceive_cmd(
    cloud: Path = typer.Argument(..., help="Recorded cloud: .pcd .ply .xyz .npy .npz, a depth .png/.npy (with "
                                 "--intrinsics), or a ROS 1/2 bag with PointCloud2 messages."),
    classifier: Optional[Path] = typer.Option(None, "--classifier", help="classifier.h5 from ks train-svm "
                                              "(without it objects are 'unlabelled')."),
    out: Path = out_option("scene.h5", "Output scene artifact (HDF5)."),
    force: bool = force_option(),
    as_json: bool = json_option(),
    ply: Optional[Path] = typer.Option(None, "--ply", help="Write a colour-coded segmentation PLY here."),
    png: Optional[Path] = typer.Option(None, "--png", help="Write a top-down and side view with boxes and labels here."),
    extrinsic: Optional[Path] = typer.Option(None, "--extrinsic", help="Camera-to-base 4 x 4 rigid transform "
                                             "(.npy or JSON) applied after --crop-box."),
    intrinsics: Optional[Path] = typer.Option(None, "--intrinsics", help="Intrinsics JSON for depth images "
                                              "(fx, fy, cx, cy, width, height, depth_scale)."),
    depth_scale: Optional[float] = typer.Option(None, "--depth-scale", help="Depth PNG units per metre "
                                                "(default: the intrinsics' depth_scale, else 1000)."),
    topic: Optional[str] = typer.Option(None, "--topic", help="Bag topic with PointCloud2 messages."),
    frame_index: int = typer.Option(0, "--frame-index", help="Which message of the topic (0 = first, -1 = last)."),
    viewpoint: Optional[str] = typer.Option(None, "--viewpoint", metavar="X,Y,Z", help="Sensor position in the "
                                            "base frame (default: the extrinsic's translation, else the origin)."),
    min_confidence: float = typer.Option(0.5, "--min-confidence", min=0.0, max=1.0,
                                         help="Class probability below which an object is 'unknown'."),
    seed: int = seed_option(0),
    voxel_size: float = _VOXEL, crop_box: Optional[str] = _CROP, plane_threshold: float = _PLANE_THR,
    plane_iterations: int = _PLANE_IT, ransac_sample: int = _RANSAC_SAMPLE, max_planes: int = _MAX_PLANES,
    plane_stop_fraction: float = _STOP_FRAC, plane_min_extent: float = _MIN_EXTENT,
    plane_min_fraction: float = _MIN_FRAC, up: str = _UP, table_max_tilt: float = _TILT,
    max_height: float = _MAX_H, hull: bool = _HULL, cluster_tolerance: float = _TOL,
    min_cluster_size: int = _MIN_CL, max_cluster_size: int = _MAX_CL,
    objects: str = typer.Option("on-support", "--objects", metavar="on-support|all",
                                help="'on-support': the clusters standing on the table; 'all': every cluster left "
                                "after the planes are peeled (PCL's cluster-extraction tutorial)."),
    split: bool = _SPLIT, split_cell: float = _SPLIT_CELL, concavity_tolerance: float = _CONCAVITY,
    smoothness: float = _SMOOTH,
    stride: int = typer.Option(2, "--stride", min=1, max=16, help="Organised clouds (640 x 480 PCD, (H, W, 3) "
                               ".npy, depth images) only: keep every N-th pixel per image axis before the voxel "
                               "grid (1 = all)."),
) -> None:
    """Find the supporting plane and the objects on it in a recorded cloud; label them and estimate their poses.

    Pipeline: crop, voxel grid, RANSAC planes (least-squares refit), table = dominant plane
    closest to up, remove planes and everything off the table, Euclidean clustering, splitting
    at concave creases, features, RBF-SVM, shape-prior corrected pose. All lengths in metres,
    results in the base frame. scene.h5 holds the instance mask point_labels (input order).
    """
    from dataclasses import replace

    from ks_cli.artifacts import check_output, input_record
    from ks_cli.io.classifier import load_classifier
    from ks_cli.io.scene import write_scene
    from ks_cli.perception.io import read_cloud, read_extrinsic
    from ks_cli.perception.pipeline import perceive

    check_output(out, force)
    for extra in (ply, png):
        if extra is not None and extra.exists() and not force:
            raise KsError("output exists; pass --force to replace it", extra)
    params = _params(voxel_size, crop_box, plane_threshold, plane_iterations, ransac_sample, max_planes,
                     plane_stop_fraction, plane_min_extent, plane_min_fraction, up, table_max_tilt, max_height,
                     hull, cluster_tolerance, min_cluster_size, max_cluster_size, seed, min_confidence,
                     extrinsic_given=extrinsic is not None)
    params = replace(params, objects=objects, split=split, split_cell=split_cell,
                     concavity_tolerance_deg=concavity_tolerance, smoothness_deg=smoothness, stride=stride)
    T = read_extrinsic(extrinsic) if extrinsic is not None else None
    clf = load_classifier(classifier) if classifier is not None else None
    data = read_cloud(cloud, intrinsics=intrinsics, depth_scale=depth_scale, topic=topic, frame_index=frame_index)
    vp = np.asarray(_floats(viewpoint, 3, "--viewpoint")) if viewpoint else None
    if data.n_input_points == 0:
        raise KsError("the cloud is empty (no points)", cloud)
    if len(data.points) == 0:
        raise KsError(f"all {data.n_input_points} points are NaN/inf", cloud)
    try:
        result = perceive(data.for_perception(), params, clf, viewpoint=vp, extrinsic=T)
    except KsError as exc:
        raise KsError(str(exc), cloud) from None
    point_labels = result.point_labels()
    if clf is not None:
        trained = (clf.training_config_ or {}).get("perception", {}).get("voxel_size")
        if trained is not None and abs(float(trained) - params.voxel_size) > 1e-9:
            result.warnings.append(f"classifier features were computed at --voxel-size {trained}, "
                                   f"this run uses {params.voxel_size}")
    inputs: list[Any] = [input_record(cloud)] if cloud.is_file() else []
    if classifier is not None:
        inputs.append(input_record(classifier))
    if extrinsic is not None:
        inputs.append(input_record(extrinsic))
    config = {"perception": params.to_dict(), "classifier": str(classifier) if classifier else None,
              "extrinsic": None if T is None else T.tolist(), "topic": topic, "frame_index": frame_index,
              "intrinsics": str(intrinsics) if intrinsics else None, "source_format": data.format,
              "frame_id": data.frame_id}
    write_scene(out, result, config=config, inputs=inputs, seed=seed, force=force, point_labels=point_labels)
    if ply is not None:
        from ks_cli.perception.io import write_labelled_ply
        from ks_cli.plots.perception import mask_colors

        write_labelled_ply(ply, data.for_perception(), point_labels, mask_colors(point_labels))
    if png is not None:
        from ks_cli.plots.perception import plot_scene

        plot_scene(result, png, point_labels=point_labels, points=data.for_perception())
    summary = result.summary()
    summary["out"] = str(out)
    summary["classifier"] = str(classifier) if classifier else None
    for w in result.warnings:
        console.print(f"[yellow]warning:[/yellow] {w}")
    if as_json:
        print_json(summary)
        return
    from rich.table import Table

    tab = result.table
    console.print(f"{cloud}: {data.n_input_points} points ({summary['n_dropped_invalid']} NaN/inf dropped), "
                  f"{len(result.cloud)} after the voxel grid; table plane "
                  f"{np.round(tab.coefficients, 4).tolist()} with {tab.n_inliers} inliers; {len(result.planes)} planes")
    t = Table(title=f"{len(result.objects)} objects (base frame, m)")
    for col in ("#", "label", "conf", "points", "centroid", "extent", "correction"):
        t.add_column(col)
    for i, o in enumerate(result.objects):
        t.add_row(str(i), o.label, "-" if not np.isfinite(o.confidence) else f"{o.confidence:.2f}", str(o.n_points),
                  " ".join(f"{v:.3f}" for v in o.centroid), " ".join(f"{v:.3f}" for v in o.extent),
                  f"{np.linalg.norm(o.correction) * 1000:.1f} mm")
    console.print(t)
    console.print(f"wrote {out}")


def register(app: typer.Typer) -> None:
    app.command("simulate-scenes")(simulate_scenes_cmd)
    app.command("train-svm")(train_svm_cmd)
    app.command("perceive")(perceive_cmd)
