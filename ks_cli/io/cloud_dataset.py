"""The ``cloud_dataset`` artifact: labelled tabletop clouds with per-point ground truth.

Layout::

    scenes/scene_0000/   points (N, 3) float32 [m, robot base frame]; instance (N,) int16
                         (k = object k, -1 table, -2 other); names, labels (K,) str;
                         positions (K, 3) [m]; quats (K, 4) w-first; unoccluded (K,) uint8;
                         camera_pose (4, 4) camera-to-base (optical frame);
                         @attrs: intrinsics (fx, fy, cx, cy, width, height)
    classes              sorted class labels present
    root config          the SceneConfig and generation options; seed: the generation seed
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.artifacts import Dataset, read_artifact, write_artifact
from ks_cli.errors import KsError
from ks_cli.sim.camera import Intrinsics
from ks_cli.sim.scenes import RenderedScene


def _strs(v: Any) -> list[str]:
    if isinstance(v, str):
        return [v]
    if isinstance(v, np.ndarray):
        return [str(x) for x in v.tolist()]
    return [str(x) for x in v]


def write_cloud_dataset(path: str | Path, scenes: Sequence[RenderedScene], *, config=None, seed=None, inputs=(),
                        force: bool = False) -> Path:
    """Write scenes as a ``cloud_dataset`` artifact."""
    groups: dict[str, Any] = {}
    for i, s in enumerate(scenes):
        g: dict[str, Any] = {
            "points": Dataset(np.asarray(s.points, dtype=np.float32), units="m"),
            "instance": np.asarray(s.instance, dtype=np.int16),
            "positions": Dataset(np.asarray(s.positions, dtype=np.float64).reshape(-1, 3), units="m"),
            "quats": np.asarray(s.quats, dtype=np.float64).reshape(-1, 4),
            "unoccluded": np.asarray(s.unoccluded, dtype=np.uint8),
            "camera_pose": Dataset(np.asarray(s.camera_pose, dtype=np.float64), units="m"),
            "@attrs": {"intrinsics": s.intrinsics.to_dict(), "n_objects": len(s.labels)},
        }
        if s.labels:
            g["names"] = list(s.names)
            g["labels"] = list(s.labels)
        groups[f"scene_{i:04d}"] = g
    classes = sorted({lab for s in scenes for lab in s.labels})
    tree: dict[str, Any] = {"scenes": groups, "@attrs": {"n_scenes": len(scenes)}}
    if classes:
        tree["classes"] = classes
    return write_artifact(path, "cloud_dataset", tree, config=config, inputs=inputs, seed=seed, force=force)


def read_cloud_dataset(path: str | Path) -> list[RenderedScene]:
    """Scenes of a ``cloud_dataset`` artifact (in file order)."""
    art = read_artifact(path, "cloud_dataset")
    scenes = []
    try:
        for key in sorted(art.tree.get("scenes", {})):
            if key.startswith("@"):
                continue
            g = art.tree["scenes"][key]
            intr = g.get("@attrs", {}).get("intrinsics") or {}
            scenes.append(RenderedScene(
                points=np.asarray(g["points"], dtype=np.float32).reshape(-1, 3),
                instance=np.asarray(g["instance"], dtype=np.int16).reshape(-1),
                names=_strs(g.get("names", [])), labels=_strs(g.get("labels", [])),
                positions=np.asarray(g["positions"], dtype=np.float64).reshape(-1, 3),
                quats=np.asarray(g["quats"], dtype=np.float64).reshape(-1, 4),
                unoccluded=np.asarray(g["unoccluded"]).astype(bool).reshape(-1),
                camera_pose=np.asarray(g["camera_pose"], dtype=np.float64),
                intrinsics=Intrinsics(**intr) if intr else Intrinsics(),
            ))
    except KeyError as exc:
        raise KsError(f"cloud_dataset scene lacks '{exc.args[0]}' (damaged or written by another tool)", art.path) from None
    if not scenes:
        raise KsError("cloud_dataset holds no scenes", art.path)
    return scenes
