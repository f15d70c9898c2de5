"""Perception benchmark: `ks perceive`'s pipeline on one 640 x 480 rendered scene (307,200 points).

Prints frames per second of the library call ``ks_cli.perception.pipeline.perceive`` (crop, voxel
grid, RANSAC planes with refit, table choice and filters, Euclidean clustering, features, RBF-SVM,
pose), with the time of each stage, next to the same Open3D steps run on the full-resolution
cloud without down-sampling (``segment_plane`` on every point, ``cluster_dbscan`` on what is left,
normals and FPFH per cluster), measured in the same run, and the ratio. Target: >= 30 frames per
second for the library call on this 2-core machine.

Other jobs share the 2 cores, so the median wall time of a frame is printed with the fastest
frame (the least disturbed) and the CPU time of the process per frame.

    python benchmarks/bench_perception.py            # 15 timed frames, baseline twice
    python benchmarks/bench_perception.py --quick    # 5 frames, baseline once (smoke test)
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ks_cli._o3d import o3d  # noqa: E402
from ks_cli.perception.classifier import ClusterClassifier  # noqa: E402
from ks_cli.perception.features import FEATURE_NAMES, FEATURE_SET  # noqa: E402
from ks_cli.perception.pipeline import PerceptionParams, perceive, training_samples  # noqa: E402
from ks_cli.sim.scenes import SceneConfig, random_scene  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def full_frame(seed: int = 3):
    """A rendered scene with a return on every pixel (307,200 points: a wall 3 m behind the table
    catches the rays above the horizon) and RealSense-like noise."""
    import mujoco

    from ks_cli.sim.camera import DepthCamera, DepthNoise
    from ks_cli.sim.mjcf import MjcfFragment
    from ks_cli.sim.world import build_world_xml

    rng = np.random.default_rng(seed)
    cfg = SceneConfig(n_objects=(5, 5))
    placements, pose = random_scene(rng, cfg)
    wall = MjcfFragment(worldbody='<geom name="backdrop" type="box" size="0.05 20 20" pos="4 0 0" group="0"/>')
    model = mujoco.MjModel.from_xml_string(build_world_xml(placements, [wall]))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    noise = DepthNoise(edge_dropout=0.0, random_dropout=0.0, max_incidence_deg=90.0)
    pts, _ = DepthCamera(model, cfg.intrinsics, pose, noise, seed=seed).capture(data)
    return pts, pose, [p.spec.label for p in placements]


def train_classifier(quick: bool) -> ClusterClassifier:
    from ks_cli.io.cloud_dataset import read_cloud_dataset

    scenes = read_cloud_dataset(REPO / "sample_data/clouds/train_dataset.h5")
    if quick:
        scenes = scenes[:12]
    X, y, _ = training_samples(scenes, PerceptionParams())
    return ClusterClassifier(cv=3, feature_names=FEATURE_NAMES, feature_set=FEATURE_SET).fit(X, y)


def open3d_baseline(points: np.ndarray, params: PerceptionParams, viewpoint: np.ndarray) -> dict[str, float]:
    """The same steps with Open3D on the full-resolution cloud, no voxel grid."""
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    t["to_open3d"] = time.perf_counter() - t0
    s = time.perf_counter()
    o3d.utility.random.seed(params.seed)
    model, inl = pcd.segment_plane(params.plane_threshold, 3, params.plane_iterations, 1.0)
    rest = pcd.select_by_index(inl, invert=True)
    o3d.utility.random.seed(params.seed + 1)
    _, inl2 = rest.segment_plane(params.plane_threshold, 3, params.plane_iterations, 1.0)
    rest = rest.select_by_index(inl2, invert=True)
    n = np.asarray(model[:3])
    h = np.asarray(rest.points) @ n + model[3]
    rest = rest.select_by_index(np.flatnonzero(h * np.sign(n[2]) > params.plane_threshold))
    t["planes"] = time.perf_counter() - s
    s = time.perf_counter()
    labels = np.asarray(rest.cluster_dbscan(eps=params.cluster_tolerance, min_points=1))
    t["cluster_dbscan"] = time.perf_counter() - s
    s = time.perf_counter()
    for k in range(labels.max() + 1 if labels.size else 0):
        idx = np.flatnonzero(labels == k)
        if params.min_cluster_size <= idx.size <= params.max_cluster_size:
            c = rest.select_by_index(idx)
            c.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=params.normal_radius, max_nn=30))
            c.orient_normals_towards_camera_location(viewpoint)
            o3d.pipelines.registration.compute_fpfh_feature(
                c, o3d.geometry.KDTreeSearchParamHybrid(radius=params.fpfh_radius, max_nn=100))
    t["features"] = time.perf_counter() - s
    t["total"] = time.perf_counter() - t0
    return t


def time_frames(points: np.ndarray, params: PerceptionParams, clf: ClusterClassifier, vp: np.ndarray,
                frames: int) -> tuple[list[dict[str, float]], list[float], object]:
    """Per-frame stage timings (wall, s), CPU seconds per frame, and the last result."""
    perceive(points, params, clf, viewpoint=vp)  # warm-up (Open3D thread pool, first-call costs)
    runs, cpu = [], []
    for _ in range(frames):
        c0 = time.process_time()
        r = perceive(points, params, clf, viewpoint=vp)
        cpu.append(time.process_time() - c0)
        runs.append(r.timings)
    return runs, cpu, r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke mode: 5 frames, baseline once")
    ap.add_argument("--json", action="store_true", help="print the numbers as one JSON object")
    ap.add_argument("--frames", type=int, default=None, help="timed frames (default 15, --quick 5)")
    args = ap.parse_args(argv)
    frames, base_repeat = (5, 1) if args.quick else (15, 2)
    frames = args.frames or frames
    points, pose, truth = full_frame()
    vp = pose[:3, 3]
    params = PerceptionParams()
    clf = train_classifier(args.quick)
    runs, cpu, r = time_frames(points, params, clf, vp, frames)
    stages = [k for k in runs[0] if k != "total"]
    med = {k: float(np.median([x[k] for x in runs])) for k in runs[0]}
    fastest = float(min(x["total"] for x in runs))
    # crop-box variant: the table region only (what a deployed camera would be configured with)
    box = (0.05, -0.65, 0.70, 1.05, 0.65, 1.30)
    boxed = [perceive(points, PerceptionParams(crop_box=box), clf, viewpoint=vp).timings["total"]
             for _ in range(frames)]
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    base = [open3d_baseline(points, params, vp) for _ in range(base_repeat)]
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    bmed = {k: float(np.median([b[k] for b in base])) for k in base[0]}
    labels = sorted(o.label for o in r.objects)
    res = {
        "n_points": int(len(points)), "frames": frames, "objects": labels, "truth": sorted(truth),
        "pipeline_s": med, "pipeline_fps": 1.0 / med["total"], "pipeline_fastest_frame_fps": 1.0 / fastest,
        "pipeline_cpu_s_per_frame": float(np.median(cpu)),
        "pipeline_crop_box_fps": 1.0 / float(np.median(boxed)),
        "pipeline_fastest_frame_s": {k: float(v) for k, v in min(runs, key=lambda x: x["total"]).items()},
        "open3d_full_resolution_s": bmed, "open3d_fps": 1.0 / bmed["total"],
        "speedup_vs_open3d": bmed["total"] / med["total"], "peak_rss_growth_mb_in_open3d_baseline": (rss1 - rss0) / 1024,
        "target_fps": 30.0,
    }
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"perception benchmark: one rendered 640 x 480 scene, {len(points)} points, 5 objects "
          f"({', '.join(sorted(truth))}); median of {frames} frames")
    print(f"  ks perceive library call    {med['total'] * 1e3:8.1f} ms  {res['pipeline_fps']:6.1f} fps  (target >= 30; "
          f"fastest frame {fastest * 1e3:.1f} ms = {1.0 / fastest:.1f} fps, CPU {np.median(cpu) * 1e3:.1f} ms/frame)")
    fast = res["pipeline_fastest_frame_s"]
    for k in stages:
        print(f"      {k:22s}  {med[k] * 1e3:8.1f} ms   (fastest frame {fast[k] * 1e3:6.1f} ms)")
    print(f"  same, with a crop box       {np.median(boxed) * 1e3:8.1f} ms  {res['pipeline_crop_box_fps']:6.1f} fps")
    print(f"  Open3D, full resolution     {bmed['total'] * 1e3:8.1f} ms  {res['open3d_fps']:6.1f} fps  "
          f"(ratio {res['speedup_vs_open3d']:.1f}x slower than the pipeline)")
    for k in bmed:
        if k != "total":
            print(f"      {k:22s}  {bmed[k] * 1e3:8.1f} ms")
    print(f"  labels found: {', '.join(labels)}")
    if res["pipeline_fps"] < 30:
        print("  below 30 fps: see docs/perception.md (benchmark) for what it would take")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
