"""The perception options shared by ``ks train-svm`` and ``ks perceive`` (defaults = `PerceptionParams`), and
their parsing into `ks_cli.perception.pipeline.PerceptionParams`; progress bar and confusion table."""

from __future__ import annotations

import numpy as np
import typer

from ks_cli.commands._common import console
from ks_cli.errors import KsError

VOXEL = typer.Option(0.004, "--voxel-size", help="Voxel grid cell in metres (0 = no down-sampling).", min=0.0)
CROP = typer.Option(None, "--crop-box", metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
                     help="Keep only points inside this box (metres, in the cloud's own frame, before --extrinsic).")
PLANE_THR = typer.Option(0.007, "--plane-threshold", help="RANSAC plane inlier distance in metres; points lower "
                          "than this above the table are removed too.", min=0.0)
PLANE_IT = typer.Option(200, "--plane-iterations", help="RANSAC iterations per plane.", min=1)
RANSAC_SAMPLE = typer.Option(2000, "--ransac-sample", help="RANSAC scores hypotheses on this many random points "
                              "(0 = all); inliers are then taken from the whole cloud.", min=0)
MAX_PLANES = typer.Option(3, "--max-planes", help="Peel off up to N planes, largest first (table, floor, walls).", min=1)
STOP_FRAC = typer.Option(0.2, "--plane-stop-fraction", help="Stop peeling planes when fewer than this fraction "
                          "of the points remain.", min=0.0, max=1.0)
MIN_EXTENT = typer.Option(0.25, "--plane-min-extent", help="Metres: a further plane must span at least this along "
                           "both in-plane axes (smaller ones are object faces: peeling stops).", min=0.0)
MIN_FRAC = typer.Option(0.05, "--plane-min-fraction", help="The supporting plane must hold at least this fraction "
                         "of the (down-sampled) points.", min=0.0, max=1.0)
UP = typer.Option("auto", "--up", metavar="auto|X,Y,Z", help="Up axis of the base frame. 'auto': +z of the base "
                   "frame when --extrinsic is given, otherwise the normal of the dominant plane (facing the sensor).")
TILT = typer.Option(25.0, "--table-max-tilt", help="Degrees: the table's normal lies within this of the up axis.")
MAX_H = typer.Option(0.5, "--max-height", help="Metres: points higher than this above the table are dropped.")
HULL = typer.Option(True, "--hull/--no-hull", help="Keep only points above the convex hull of the table's inliers "
                     "(PCL's polygonal prism).")
TOL = typer.Option(0.012, "--cluster-tolerance", help="Euclidean clustering radius eps in metres (Eq. 5).", min=0.0)
MIN_CL = typer.Option(15, "--min-cluster-size", help="Minimum points per cluster (Eq. 5's M_np).", min=1)
MAX_CL = typer.Option(50000, "--max-cluster-size", help="Maximum points per cluster (larger ones are dropped).", min=1)


def parse_floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise KsError(f"{flag}: expected {n} comma-separated numbers, got '{text}'") from None
    if len(vals) != n or not all(np.isfinite(vals)):
        raise KsError(f"{flag}: expected {n} comma-separated finite numbers, got '{text}'")
    return vals


def perception_params(voxel_size, crop_box, plane_threshold, plane_iterations, ransac_sample, max_planes, plane_stop_fraction,
            plane_min_extent, plane_min_fraction, up, table_max_tilt, max_height, hull, cluster_tolerance,
            min_cluster_size, max_cluster_size, seed, min_confidence=0.5, extrinsic_given=False):
    from ks_cli.perception.pipeline import PerceptionParams

    box = None
    if crop_box:
        box = parse_floats(crop_box, 6, "--crop-box")
        if not all(box[i] < box[i + 3] for i in range(3)):
            raise KsError(f"--crop-box: each minimum must be below its maximum, got {crop_box}")
    if up is None or up == "auto":
        up_axis = (0.0, 0.0, 1.0) if extrinsic_given else None
    else:
        up_axis = parse_floats(up, 3, "--up")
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


def progress_bar():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    console=console, transient=True)


def confusion_table(title: str, classes: list[str], m: np.ndarray, extra: str = "other"):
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
