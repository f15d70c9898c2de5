"""LeRobot datasets, v2 layout, read with pyarrow.

A dataset folder holds ``meta/info.json`` (``fps``, ``features`` with each feature's ``names``) and
``data/chunk-*/episode_*.parquet`` files with the columns ``timestamp`` (s), ``episode_index`` and
``observation.state`` (one list of J joint values per frame). Each episode is one demonstration.
Joint names come from ``features["observation.state"]["names"]`` (a list, or a dict holding one
list such as ``{"motors": [...]}``); without names the columns are matched to the hand by position.
Object metadata from the sidecar ``<dataset>.json`` next to the folder (``{"demos": {...}}`` for
per-episode objects, keyed by the demonstration name ``<dataset>_ep<index>``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.demos.csv import check_time, object_meta, read_sidecar
from ks_cli.demos.model import Demonstration
from ks_cli.errors import KsError

STATE = "observation.state"


def is_lerobot_dir(path: Path) -> bool:
    return path.is_dir() and (path / "meta" / "info.json").is_file()


def _names(feature: dict[str, Any], dim: int) -> list[str]:
    names = feature.get("names")
    if isinstance(names, dict):
        lists = [v for v in names.values() if isinstance(v, list)]
        names = lists[0] if len(lists) == 1 else None
    if isinstance(names, list) and len(names) == dim and all(isinstance(n, str) for n in names):
        return list(names)
    return [f"#{i}" for i in range(dim)]


def _state_matrix(column: Any, where: str) -> np.ndarray:
    import pyarrow as pa

    arr = column.combine_chunks()
    if pa.types.is_fixed_size_list(arr.type) or pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        if arr.null_count:
            raise KsError(f"'{STATE}' has an empty frame", where)
        offsets = np.asarray(arr.offsets) if not pa.types.is_fixed_size_list(arr.type) else None
        values = np.asarray(arr.flatten().to_numpy(zero_copy_only=False), dtype=float)
        n = len(arr)
        if n == 0:
            raise KsError("episode has no frames", where)
        if offsets is not None and np.unique(np.diff(offsets)).size > 1:
            raise KsError(f"'{STATE}' frames have different lengths", where)
        return values.reshape(n, -1)
    return np.asarray(arr.to_numpy(zero_copy_only=False), dtype=float)[:, None]


def read_lerobot(path: Path) -> list[Demonstration]:
    """Read every episode of a LeRobot v2 dataset folder (raw joint names and units)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    info_path = path / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise KsError(f"not valid JSON ({exc})", info_path) from None
    fps = float(info.get("fps", 0) or 0)
    feature = info.get("features", {}).get(STATE)
    if feature is None:
        raise KsError(f"LeRobot dataset has no '{STATE}' feature (features: {', '.join(info.get('features', {}))})",
                      info_path)
    files = sorted((path / "data").glob("chunk-*/episode_*.parquet"))
    if not files:
        raise KsError("LeRobot dataset has no data/chunk-*/episode_*.parquet files", path)
    side = read_sidecar(path)
    per = side.get("demos", {}) if isinstance(side.get("demos"), dict) else {}
    demos = []
    for f in files:
        try:
            table = pq.read_table(f)
        except (pa.ArrowInvalid, OSError) as exc:
            raise KsError(f"not a readable parquet file ({exc})", f) from None
        if STATE not in table.column_names:
            raise KsError(f"parquet file has no '{STATE}' column (columns: {', '.join(table.column_names)})", f)
        q = _state_matrix(table.column(STATE), str(f))
        if "episode_index" in table.column_names:
            ep = np.asarray(table.column("episode_index").to_numpy(zero_copy_only=False), dtype=np.int64)
        else:
            ep = np.zeros(q.shape[0], dtype=np.int64)
        if "timestamp" in table.column_names:
            t_all = np.asarray(table.column("timestamp").to_numpy(zero_copy_only=False), dtype=float)
        elif "frame_index" in table.column_names and fps > 0:
            t_all = np.asarray(table.column("frame_index").to_numpy(zero_copy_only=False), dtype=float) / fps
        else:
            raise KsError("parquet file has neither 'timestamp' nor 'frame_index' (with fps in info.json)", f)
        joints = _names(feature, q.shape[1])
        for idx in np.unique(ep):
            sel = ep == idx
            t, qe = t_all[sel], q[sel]
            bad = np.argwhere(~np.isfinite(qe))
            if bad.size:
                r, c = bad[0]
                raise KsError(f"episode {idx} frame {r}, joint '{joints[c]}': non-finite value {qe[r, c]}", f)
            check_time(t, f, what="frame", offset=0)
            name = f"{path.name}_ep{int(idx):06d}"
            obj = object_meta({**{k: v for k, v in side.items() if k != "demos"}, **per.get(name, {})}, path)
            demos.append(Demonstration(
                name=name, t=t - t[0], q=qe, joints=tuple(joints), object=obj.get("object", ""),
                object_size=obj.get("object_size", np.full(3, np.nan)), object_shape=obj.get("object_shape", ""),
                phases={}, source=str(f), fmt="lerobot",
            ))
    return demos


__all__ = ["read_lerobot", "is_lerobot_dir"]
