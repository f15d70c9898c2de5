"""HDF5 logs in the robomimic layout: ``data/demo_N/obs/<key>``, a fixed sample rate.

robomimic files have no time stamps: sample k is at ``k / rate`` (``--rate``) unless the demo has
an ``obs/timestamp`` (or ``obs/t``) dataset in seconds. The joint angles are

* the observation named by ``obs_key`` when given, else the first of `JOINT_KEYS` present: a
  (T, J) array whose column names come from its ``joint_names`` / ``names`` attribute (or the
  same attribute on ``data``); unnamed columns are matched to the hand's joints by position;
* otherwise every one-column observation, named after its key (matched by name).

Object metadata: attributes ``object``, ``object_size``, ``object_shape`` on ``data/demo_N`` (or
``data``), else the sidecar ``<stem>.json``. This reader uses h5py directly because these files
are not ``ks`` artifacts.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.demos.csv import check_time, object_meta, read_sidecar
from ks_cli.demos.model import Demonstration
from ks_cli.errors import KsError

JOINT_KEYS: tuple[str, ...] = ("joint_positions", "joint_pos", "hand_joint_pos", "robot0_joint_pos", "qpos", "q")
TIME_KEYS: tuple[str, ...] = ("timestamp", "t", "time")


def _attr_names(obj: Any) -> list[str] | None:
    for key in ("joint_names", "names"):
        if key in obj.attrs:
            v = obj.attrs[key]
            if isinstance(v, (str, bytes)):
                v = v.decode() if isinstance(v, bytes) else v
                try:
                    v = json.loads(v)
                except json.JSONDecodeError:
                    v = [s.strip() for s in v.split(",")]
            return [x.decode() if isinstance(x, bytes) else str(x) for x in np.atleast_1d(v)]
    return None


def _attrs(obj: Any) -> dict[str, Any]:
    out = {}
    for k in ("object", "object_size", "object_shape"):
        if k in obj.attrs:
            v = obj.attrs[k]
            out[k] = v.decode() if isinstance(v, bytes) else (v.tolist() if isinstance(v, np.ndarray) else v)
    return out


def _demo_sort_key(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else -1, name)


def read_robomimic(path: Path, *, rate: float, obs_key: str | None = None) -> list[Demonstration]:
    """Read every ``data/demo_*`` of a robomimic HDF5 file (raw joint names and units)."""
    import h5py

    with path.open("rb") as fh:
        magic = fh.read(8)
    if magic != b"\x89HDF\r\n\x1a\n":
        raise KsError("not an HDF5 file (bad signature: truncated or another format)", path)
    try:
        fh = h5py.File(path, "r")
    except OSError:
        raise KsError("not a readable HDF5 file (truncated or damaged)", path) from None
    side = read_sidecar(path)
    demos = []
    with fh:
        if "ks_artifact" in fh.attrs:
            kind = fh.attrs["ks_artifact"]
            kind = kind.decode() if isinstance(kind, bytes) else str(kind)
            raise KsError(f"is a ks '{kind}' artifact, not a robomimic log to ingest", path)
        if "data" not in fh or not isinstance(fh["data"], h5py.Group):
            raise KsError(f"not a robomimic file: no 'data' group (top level has: {', '.join(fh.keys()) or 'nothing'})",
                          path)
        data = fh["data"]
        names = sorted((k for k in data if isinstance(data[k], h5py.Group)), key=_demo_sort_key)
        if not names:
            raise KsError("robomimic file has no demonstrations under 'data/'", path)
        for name in names:
            g = data[name]
            where = f"data/{name}"
            if "obs" not in g or not isinstance(g["obs"], h5py.Group):
                raise KsError(f"robomimic group '{where}' has no 'obs' group", path)
            obs = g["obs"]
            try:
                key = obs_key or next((k for k in JOINT_KEYS if k in obs), None)
                if key is not None:
                    if key not in obs:
                        raise KsError(f"'{where}/obs' has no key '{key}' (has: {', '.join(obs.keys())})", path)
                    q = np.asarray(obs[key][()], dtype=float)
                    if q.ndim == 1:
                        q = q[:, None]
                    if q.ndim != 2:
                        raise KsError(f"'{where}/obs/{key}' has shape {q.shape}, expected (T, J)", path)
                    joints = _attr_names(obs[key]) or _attr_names(data) or [f"#{i}" for i in range(q.shape[1])]
                    if len(joints) != q.shape[1]:
                        raise KsError(f"'{where}/obs/{key}' has {q.shape[1]} columns but {len(joints)} joint names",
                                      path)
                else:
                    cols = [k for k in obs if k not in TIME_KEYS and obs[k].ndim <= 2
                            and (obs[k].ndim == 1 or obs[k].shape[1] == 1)]
                    if not cols:
                        raise KsError(f"'{where}/obs' has no joint observation (keys: {', '.join(obs.keys())}; "
                                      f"expected one of {', '.join(JOINT_KEYS)} or one key per joint)", path)
                    q = np.column_stack([np.asarray(obs[k][()], dtype=float).reshape(-1) for k in cols])
                    joints = cols
                tkey = next((k for k in TIME_KEYS if k in obs), None)
                t = (np.asarray(obs[tkey][()], dtype=float).reshape(-1) if tkey
                     else np.arange(q.shape[0], dtype=float) / rate)
                meta = {**{k: v for k, v in side.items() if k != "demos"},
                        **(side.get("demos", {}).get(name, {}) if isinstance(side.get("demos"), dict) else {}),
                        **_attrs(data), **_attrs(g)}
            except (OSError, ValueError, TypeError) as exc:
                raise KsError(f"cannot read '{where}' ({exc})", path) from None
            if t.shape[0] != q.shape[0]:
                raise KsError(f"'{where}' has {t.shape[0]} time stamps for {q.shape[0]} samples", path)
            bad = np.argwhere(~np.isfinite(q))
            if bad.size:
                r, c = bad[0]
                raise KsError(f"'{where}' sample {r}, joint '{joints[c]}': non-finite value {q[r, c]}", path)
            check_time(t, f"{path} ({where})", what="sample", offset=0)
            obj = object_meta(meta, path)
            demos.append(Demonstration(
                name=f"{path.stem}_{name}", t=t - t[0], q=q, joints=tuple(joints), object=obj.get("object", ""),
                object_size=obj.get("object_size", np.full(3, np.nan)), object_shape=obj.get("object_shape", ""),
                phases={}, source=str(path), fmt="robomimic",
            ))
    return demos


__all__ = ["read_robomimic", "JOINT_KEYS"]
