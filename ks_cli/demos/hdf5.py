"""HDF5 logs in the robomimic layout: ``data/demo_N/obs/<key>``, a fixed sample rate.

robomimic files have no time stamps: sample k is at ``k / rate`` (``--rate``) unless the demo has
an ``obs/timestamp`` (or ``obs/t``) dataset in seconds. The joint angles are

* the observation named by ``obs_key`` when given, else the first of `JOINT_KEYS` present: a
  (T, J) array whose column names come from its ``joint_names`` / ``names`` attribute (or the
  same attribute on ``data``); unnamed columns are matched to the hand's joints by position;
* otherwise every one-column observation, named after its key (matched by name).

Object metadata: attributes ``object``, ``object_size``, ``object_shape`` on ``data/demo_N`` (or
``data``), else the sidecar ``<stem>.json``. These files are not ``ks`` artifacts: they are read
lazily through `ks_cli.artifacts.open_foreign_hdf5` (only the joint and time observations).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.artifacts import open_foreign_hdf5
from ks_cli.demos.csv import check_time, object_meta, read_sidecar
from ks_cli.demos.model import Demonstration
from ks_cli.errors import KsError

JOINT_KEYS: tuple[str, ...] = ("joint_positions", "joint_pos", "hand_joint_pos", "robot0_joint_pos", "qpos", "q")
TIME_KEYS: tuple[str, ...] = ("timestamp", "t", "time")


def _attr_names(attrs: Mapping[str, Any]) -> list[str] | None:
    """Joint names from decoded attributes ``joint_names`` / ``names`` (JSON, comma list or array)."""
    for key in ("joint_names", "names"):
        if key in attrs:
            v = attrs[key]
            if isinstance(v, str):
                try:
                    v = json.loads(v)
                except json.JSONDecodeError:
                    v = [s.strip() for s in v.split(",")]
            return [x.decode() if isinstance(x, bytes) else str(x) for x in np.atleast_1d(v)]
    return None


def _attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """The object metadata among decoded attributes (arrays as lists)."""
    return {k: (attrs[k].tolist() if isinstance(attrs[k], np.ndarray) else attrs[k])
            for k in ("object", "object_size", "object_shape") if k in attrs}


def _demo_sort_key(name: str) -> tuple[int, str]:
    m = re.search(r"(\d+)$", name)
    return (int(m.group(1)) if m else -1, name)


def read_robomimic(path: Path, *, rate: float, obs_key: str | None = None) -> list[Demonstration]:
    """Read every ``data/demo_*`` of a robomimic HDF5 file (raw joint names and units).

    Only the joint and time observations are read; other observations (images) are never loaded.
    """
    demos = []
    with open_foreign_hdf5(path) as h5:
        side = read_sidecar(path)
        kind = h5.ks_kind()
        if kind is not None:
            raise KsError(f"is a ks '{kind}' artifact, not a robomimic log to ingest", path)
        if not h5.is_group("data"):
            raise KsError(f"not a robomimic file: no 'data' group (top level has: {', '.join(h5.keys()) or 'nothing'})",
                          path)
        names = sorted((k for k in h5.keys("data") if h5.is_group(f"data/{k}")), key=_demo_sort_key)
        if not names:
            raise KsError("robomimic file has no demonstrations under 'data/'", path)
        for name in names:
            where = f"data/{name}"
            obs = f"{where}/obs"
            if not h5.is_group(obs):
                raise KsError(f"robomimic group '{where}' has no 'obs' group", path)
            try:
                key = obs_key or next((k for k in JOINT_KEYS if h5.has(f"{obs}/{k}")), None)
                if key is not None:
                    if not h5.has(f"{obs}/{key}"):
                        raise KsError(f"'{obs}' has no key '{key}' (has: {', '.join(h5.keys(obs))})", path)
                    q = np.asarray(h5.read(f"{obs}/{key}"), dtype=float)
                    if q.ndim == 1:
                        q = q[:, None]
                    if q.ndim != 2:
                        raise KsError(f"'{obs}/{key}' has shape {q.shape}, expected (T, J)", path)
                    joints = (_attr_names(h5.attrs(f"{obs}/{key}")) or _attr_names(h5.attrs("data"))
                              or [f"#{i}" for i in range(q.shape[1])])
                    if len(joints) != q.shape[1]:
                        raise KsError(f"'{obs}/{key}' has {q.shape[1]} columns but {len(joints)} joint names",
                                      path)
                else:
                    cols = [k for k in h5.keys(obs) if k not in TIME_KEYS and h5.ndim(f"{obs}/{k}") <= 2
                            and (h5.ndim(f"{obs}/{k}") == 1 or h5.shape(f"{obs}/{k}")[1] == 1)]
                    if not cols:
                        raise KsError(f"'{obs}' has no joint observation (keys: {', '.join(h5.keys(obs))}; "
                                      f"expected one of {', '.join(JOINT_KEYS)} or one key per joint)", path)
                    q = np.column_stack([np.asarray(h5.read(f"{obs}/{k}"), dtype=float).reshape(-1) for k in cols])
                    joints = cols
                tkey = next((k for k in TIME_KEYS if h5.has(f"{obs}/{k}")), None)
                t = (np.asarray(h5.read(f"{obs}/{tkey}"), dtype=float).reshape(-1) if tkey
                     else np.arange(q.shape[0], dtype=float) / rate)
                meta = {**{k: v for k, v in side.items() if k != "demos"},
                        **(side.get("demos", {}).get(name, {}) if isinstance(side.get("demos"), dict) else {}),
                        **_attrs(h5.attrs("data")), **_attrs(h5.attrs(where))}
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
