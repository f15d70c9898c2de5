"""Writing clouds as binary PLY: plain coloured points (Open3D) and the labelled cloud of
``ks perceive --ply`` (instance label and input index per vertex)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ks_cli.errors import KsError


def write_cloud_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """Write points (N, 3) with optional colours (N, 3) in [0, 1] as binary PLY (Open3D)."""
    from ks_cli._o3d import o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64))
    if not o3d.io.write_point_cloud(str(path), pcd, write_ascii=False):
        raise KsError("could not write the PLY file", path)


def write_labelled_ply(path: str | Path, points: np.ndarray, labels: np.ndarray, colors: np.ndarray) -> None:
    """Write the labelled cloud as binary PLY: the finite input points in input order with
    ``red, green, blue`` (uchar), ``label`` (int: k-th object, -1 none) and ``index`` (int: the
    point's position in the input, NaN points counted) per vertex. Written through a temporary
    file and renamed (atomic)."""
    import os

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ok = np.flatnonzero(np.all(np.isfinite(pts), axis=1))
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                   ("label", "<i4"), ("index", "<i4")])
    v = np.empty(ok.size, dtype=dt)
    for k, c in enumerate("xyz"):
        v[c] = pts[ok, k]
    rgb = np.clip(np.round(np.asarray(colors)[ok] * 255), 0, 255).astype(np.uint8)
    v["red"], v["green"], v["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    v["label"] = np.asarray(labels)[ok]
    v["index"] = ok
    header = ("ply\nformat binary_little_endian 1.0\ncomment ks perceive: label = object index (-1 none), "
              "index = position in the input cloud\n"
              f"element vertex {ok.size}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty int label\n"
              "property int index\nend_header\n")
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(header.encode("ascii"))
            f.write(v.tobytes())
        os.replace(tmp, p)
    except OSError as exc:
        raise KsError(f"could not write the PLY file ({exc})", p) from None
