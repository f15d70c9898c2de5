"""Demonstrations <-> the ``demos`` artifact (HDF5 through `ks_cli.artifacts`).

Layout of kind ``demos`` (schema version 1, see ``docs/ingest.md``)::

    /                       root attributes of every artifact (ks_artifact, schema_version, ...)
      @hand                 JSON of the hand description (HandConfig.to_dict())
      @joints               list of str, the J joint names (column order of every q)
      @rate                 float, Hz, the uniform sample rate of every demonstration
    demos/
      <name>/
        @object             str, object name ("" when unknown)
        @object_size        float (3,), full extents x, y, z in m (NaN when unknown)
        @object_shape       str
        @source             str, the file it was read from
        @format             str, the reader (csv, bag, robomimic, lerobot)
        @index              int, position in the ingest order (groups are listed by name in HDF5)
        t                   float64 (T,), units s, starts at 0, uniform at `rate`
        q                   float64 (T, J), units rad
        phase_names         str (P,)      -- optional, names from approach/grasp/manipulate/release
        phase_start         float64 (P,), units s
        phase_end           float64 (P,), units s
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.artifacts import Dataset, read_artifact, write_artifact
from ks_cli.config import HandConfig
from ks_cli.demos.model import Demonstration
from ks_cli.errors import KsError

KIND = "demos"


def _group_name(name: str) -> str:
    clean = name.replace("/", "_").strip() or "demo"
    return "_" + clean if clean.startswith(".") else clean


def demos_tree(demos: list[Demonstration], hand: HandConfig, rate: float) -> dict[str, Any]:
    """The artifact tree of a list of demonstrations (see the module docstring)."""
    names = [_group_name(d.name) for d in demos]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise KsError(f"duplicate demonstration names: {', '.join(dup)}")
    groups: dict[str, Any] = {}
    for index, (name, d) in enumerate(zip(names, demos)):
        if tuple(d.joints) != tuple(hand.joints):
            raise KsError(f"demonstration '{d.name}' has joints {list(d.joints)}, not the hand's {list(hand.joints)}",
                          d.source or None)
        g: dict[str, Any] = {
            "@attrs": {
                "object": d.object,
                "object_size": [float(v) for v in d.object_size],
                "object_shape": d.object_shape,
                "source": d.source,
                "format": d.fmt,
                "index": index,
            },
            "t": Dataset(np.asarray(d.t, dtype=np.float64), units="s"),
            "q": Dataset(np.asarray(d.q, dtype=np.float64), units="rad"),
        }
        if d.phases:
            items = sorted(d.phases.items(), key=lambda kv: kv[1][0])
            g["phase_names"] = [k for k, _ in items]
            g["phase_start"] = Dataset(np.array([v[0] for _, v in items], dtype=np.float64), units="s")
            g["phase_end"] = Dataset(np.array([v[1] for _, v in items], dtype=np.float64), units="s")
        groups[name] = g
    return {
        # `hand` is stored as JSON text (a str attribute), decoded by `load_demos`.
        "@attrs": {"hand": json.dumps(hand.to_dict()), "joints": list(hand.joints), "rate": float(rate)},
        "demos": groups,
    }


def save_demos(
    path: str | Path,
    demos: list[Demonstration],
    hand: HandConfig,
    *,
    rate: float,
    config: dict[str, Any],
    inputs: list[Any],
    seed: Any = None,
    force: bool = False,
) -> Path:
    """Write demonstrations as a ``demos`` artifact (atomic; refuses to overwrite unless `force`).

    Parameters
    ----------
    path : output file.
    demos : demonstrations whose ``joints`` equal ``hand.joints`` and whose ``t`` is uniform at `rate`.
    hand : the hand description (stored in the root attribute ``hand``).
    rate : sample rate in Hz.
    config : the ingest parameters (root attribute ``config``).
    inputs : input paths or ``input_record`` dicts (their sha256 is recorded).
    seed : recorded seed (``None`` for ingest: nothing random).
    force : replace an existing file.
    """
    if not demos:
        raise KsError("no demonstrations to write", path)
    tree = demos_tree(demos, hand, rate)
    return write_artifact(path, KIND, tree, config=config, inputs=inputs, seed=seed, force=force)


def _as_list(value: Any) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        return [value]
    return [str(v) for v in value]


def load_demos(path: str | Path) -> tuple[list[Demonstration], dict[str, Any]]:
    """Read a ``demos`` artifact.

    Returns
    -------
    demos : list of `Demonstration`, in ingest order.
    info : dict with ``hand`` (dict, see `HandConfig.to_dict`), ``joints`` (list of str),
        ``rate`` (Hz), ``config``, ``inputs``, ``seed``, ``schema_version`` and every other root attribute.

    Raises
    ------
    KsError
        Naming the file when it is missing, not a ``demos`` artifact, of a newer schema, or damaged.
    """
    p = Path(path)
    art = read_artifact(p, KIND)
    info = dict(art.attrs)
    hand = info.get("hand")
    if isinstance(hand, str):
        try:
            hand = json.loads(hand)
        except json.JSONDecodeError:
            raise KsError("damaged 'hand' attribute (not JSON)", p) from None
    info["hand"] = hand or {}
    joints = tuple(_as_list(info.get("joints")))
    info["joints"] = list(joints)
    info["schema_version"] = art.schema_version
    groups = art.tree.get("demos")
    if not isinstance(groups, dict):
        raise KsError("damaged demos artifact: no 'demos' group", p)
    names = sorted((n for n in groups if not n.startswith("@") and isinstance(groups[n], dict)),
                   key=lambda n: (int(groups[n].get("@attrs", {}).get("index", 1 << 62)), n))
    demos = []
    for name in names:
        g = groups[name]
        if not isinstance(g, dict) or "t" not in g or "q" not in g:
            raise KsError(f"damaged demos artifact: group 'demos/{name}' lacks t or q", p)
        a = g.get("@attrs", {})
        t = np.atleast_1d(np.asarray(g["t"], dtype=float))
        q = np.asarray(g["q"], dtype=float)
        if q.ndim != 2 or q.shape[0] != t.shape[0] or (joints and q.shape[1] != len(joints)):
            raise KsError(f"damaged demos artifact: 'demos/{name}' has t {t.shape} and q {q.shape}", p)
        phases: dict[str, tuple[float, float]] = {}
        if "phase_names" in g:
            pn = _as_list(g["phase_names"])
            ps = np.atleast_1d(np.asarray(g.get("phase_start", []), dtype=float))
            pe = np.atleast_1d(np.asarray(g.get("phase_end", []), dtype=float))
            if not (len(pn) == ps.size == pe.size):
                raise KsError(f"damaged demos artifact: 'demos/{name}' phase arrays differ in length", p)
            phases = {n: (float(s), float(e)) for n, s, e in zip(pn, ps, pe)}
        size = np.asarray(a.get("object_size", [np.nan] * 3), dtype=float).reshape(-1)
        if size.size != 3:
            size = np.full(3, np.nan)
        demos.append(Demonstration(
            name=name, t=t, q=q, joints=joints or tuple(f"j{i}" for i in range(q.shape[1])),
            object=str(a.get("object", "")), object_size=size, object_shape=str(a.get("object_shape", "")),
            phases=phases, source=str(a.get("source", "")), fmt=str(a.get("format", "")),
        ))
    return demos, info


__all__ = ["save_demos", "load_demos", "demos_tree", "KIND"]
