"""``ks perceive``: one recorded cloud -> segmented, classified objects (`ks_cli.perception.pipeline`)."""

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
    seed_option,
)
from ks_cli.commands._perception_options import (
    parse_floats,
    perception_params,
    with_perception_options,
)
from ks_cli.errors import KsError


@with_perception_options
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
    perception: Optional[dict[str, Any]] = None,  # the shared perception options (with_perception_options)
    objects: str = typer.Option("on-support", "--objects", metavar="on-support|all",
                                help="'on-support': the clusters standing on the table; 'all': every cluster left "
                                "after the planes are peeled (PCL's cluster-extraction tutorial)."),
    split: bool = typer.Option(True, "--split/--no-split", help="Split touching and stacked objects at concave "
                               "creases (LCCP-style convexity merging of patches) after the Euclidean clustering."),
    split_cell: float = typer.Option(0.01, "--split-cell", min=0.001, max=0.2,
                                     help="Metres: patch size of the splitting."),
    concavity_tolerance: float = typer.Option(10.0, "--concavity-tolerance", min=0.0, max=89.9,
                                              help="Degrees: concave links between patches flatter than this are "
                                              "not cuts."),
    smoothness: float = typer.Option(13.0, "--smoothness", min=0.1, max=89.9,
                                     help="Degrees: neighbouring patches whose normals differ by less than this "
                                     "form one smooth facet before the convexity merge."),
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
    params = perception_params(perception, seed, min_confidence, extrinsic_given=extrinsic is not None)
    params = replace(params, objects=objects, split=split, split_cell=split_cell,
                     concavity_tolerance_deg=concavity_tolerance, smoothness_deg=smoothness, stride=stride)
    T = read_extrinsic(extrinsic) if extrinsic is not None else None
    clf = load_classifier(classifier) if classifier is not None else None
    data = read_cloud(cloud, intrinsics=intrinsics, depth_scale=depth_scale, topic=topic, frame_index=frame_index)
    vp = np.asarray(parse_floats(viewpoint, 3, "--viewpoint")) if viewpoint else None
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
