"""Decoding a ``sensor_msgs/PointCloud2`` message (any field layout, either byte order) into x, y, z."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.errors import KsError

_PF_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def pointcloud2_to_xyz(msg: Any, path: str | Path = "") -> np.ndarray:
    """(height*width, 3) x, y, z of a ``sensor_msgs/PointCloud2`` message (any field layout)."""
    fields = {f.name: f for f in msg.fields}
    if not all(k in fields for k in ("x", "y", "z")):
        raise KsError(f"PointCloud2 lacks x/y/z fields (has {sorted(fields)})", path)
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for k in ("x", "y", "z"):
        f = fields[k]
        if f.datatype not in _PF_DTYPES:
            raise KsError(f"PointCloud2 field {k} has unknown datatype {f.datatype}", path)
        names.append(k)
        formats.append(endian + _PF_DTYPES[f.datatype])
        offsets.append(int(f.offset))
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(msg.point_step)})
    n = int(msg.height) * int(msg.width)
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data.tobytes(), dtype=np.uint8)
    rows = []
    for r in range(int(msg.height)):
        row = data[r * int(msg.row_step): r * int(msg.row_step) + int(msg.width) * int(msg.point_step)]
        rows.append(np.frombuffer(row.tobytes(), dtype=dt, count=int(msg.width)))
    arr = np.concatenate(rows) if rows else np.zeros(0, dtype=dt)
    if arr.size != n:
        raise KsError(f"PointCloud2 data holds {arr.size} points, expected {n}", path)
    return np.stack([arr["x"].astype(np.float64), arr["y"].astype(np.float64), arr["z"].astype(np.float64)], axis=1)
