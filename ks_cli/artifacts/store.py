"""Writing (atomically) and reading ``ks`` artifacts: root attributes, kind and schema checks."""

from __future__ import annotations

import datetime as _dt
import json
import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ks_cli import __version__
from ks_cli.artifacts.files import check_output, input_record, target_mode
from ks_cli.artifacts.h5tree import (
    H5_DAMAGE,
    damage,
    h5py_module,
    json_default,
    read_attrs,
    read_tree,
    write_attrs,
    write_tree,
)
from ks_cli.artifacts.schema import LIBVER, ROOT_ATTRS, SCHEMA_VERSIONS, Artifact
from ks_cli.errors import KsError


def write_artifact(
    path: str | Path,
    kind: str,
    tree: Mapping[str, Any],
    *,
    config: Mapping[str, Any] | None = None,
    inputs: Iterable[Mapping[str, str] | str | Path] = (),
    seed: Any = None,
    force: bool = False,
) -> Path:
    """Write an artifact atomically (temporary file in the same folder, fsync, rename).

    Parameters
    ----------
    path : the artifact's path.
    kind : one of `SCHEMA_VERSIONS`.
    tree : the content (see the module docstring).
    config : the parameters used (stored as JSON).
    inputs : input files, as paths or ``input_record`` dicts (their sha256 is recorded).
    seed : the seed of the stage's random steps (recorded as JSON).
    force : replace an existing file.

    Returns
    -------
    The path written.
    """
    if kind not in SCHEMA_VERSIONS:
        raise ValueError(f"unknown artifact kind {kind!r}")
    clash = set(tree.get("@attrs", {})) & set(ROOT_ATTRS)
    if clash:
        raise ValueError(f"root attributes {sorted(clash)} are reserved")
    p = check_output(path, force)
    records = [dict(r) if isinstance(r, Mapping) else input_record(r) for r in inputs]
    root_attrs = {
        "ks_artifact": kind,
        "schema_version": SCHEMA_VERSIONS[kind],
        "ks_version": __version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "config": dict(config or {}),
        "inputs": records,
        "seed": seed,
    }
    h5py = h5py_module()
    parent = p.parent if str(p.parent) else Path(".")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with h5py.File(tmp, "w", libver=LIBVER) as fh:
            write_attrs(fh, root_attrs)
            # root attributes are plain (readable by any HDF5 tool); only config/inputs/seed are JSON
            write_tree(fh, tree)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, target_mode(p))   # mkstemp makes it 0600; give it what open(path, "w") would
        os.replace(tmp, p)
        try:
            dfd = os.open(parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p


def _open_checked(path: Path):
    h5py = h5py_module()
    if not path.exists():
        raise KsError("no such file", path)
    if path.is_dir():
        raise KsError("is a folder, not an artifact file", path)
    try:
        return h5py.File(path, "r")
    except H5_DAMAGE:
        raise KsError("not a readable HDF5 file (truncated, damaged or another format)", path) from None


def read_header(path: str | Path) -> dict[str, Any]:
    """Root attributes of any ``ks`` artifact (kind not checked)."""
    p = Path(path)
    with _open_checked(p) as fh:
        try:
            attrs = read_attrs(fh)
        except H5_DAMAGE as exc:
            raise KsError(f"damaged artifact ({damage(exc)})", p) from None
    if "ks_artifact" not in attrs:
        raise KsError("HDF5 file is not a ks artifact (no 'ks_artifact' attribute)", p)
    return attrs


def read_artifact(path: str | Path, kind: str | Iterable[str] | None = None) -> Artifact:
    """Read a whole artifact, checking its kind and schema version.

    Raises `KsError` naming the file when it is missing, not HDF5, not a ``ks`` artifact, of
    another kind, or of a newer schema version than this ``ks`` reads.
    """
    p = Path(path)
    with _open_checked(p) as fh:
        try:
            attrs = read_attrs(fh)
            if "ks_artifact" not in attrs:
                raise KsError("HDF5 file is not a ks artifact (no 'ks_artifact' attribute)", p)
            found = str(attrs["ks_artifact"])
            wanted = [kind] if isinstance(kind, str) else (list(kind) if kind is not None else None)
            if wanted is not None and found not in wanted:
                raise KsError(f"is a '{found}' artifact, expected {' or '.join(repr(w) for w in wanted)}", p)
            version = int(attrs.get("schema_version", -1))
            supported = SCHEMA_VERSIONS.get(found)
            if supported is None:
                raise KsError(f"unknown artifact kind '{found}'", p)
            if version > supported:
                raise KsError(
                    f"'{found}' schema version {version} is newer than this ks reads ({supported}); upgrade ks", p)
            if version < 1:
                raise KsError(f"invalid schema version {version}", p)
            tree = read_tree(fh)
        except KsError:
            raise
        except H5_DAMAGE as exc:
            raise KsError(f"damaged artifact ({damage(exc)})", p) from None
    own = {k: v for k, v in tree.pop("@attrs", {}).items() if k not in ROOT_ATTRS}
    if own:
        tree["@attrs"] = own
    return Artifact(path=p, kind=found, schema_version=version, attrs=attrs, tree=tree)


def describe_artifact(path: str | Path) -> dict[str, Any]:
    """A JSON-able description of an artifact: root attributes and the tree of groups/datasets."""
    h5py = h5py_module()
    p = Path(path)
    header = read_header(p)

    def walk(group: Any) -> list[dict[str, Any]]:
        rows = []
        for key, item in group.items():
            a = json.loads(json.dumps(read_attrs(item), default=json_default))
            if isinstance(item, h5py.Group):
                rows.append({"name": key, "type": "group", "attrs": a, "children": walk(item)})
            else:
                units = a.pop("units", None)
                rows.append({"name": key, "type": "dataset", "shape": list(item.shape),
                             "dtype": "string" if item.dtype.kind in ("O", "S") else str(item.dtype),
                             "units": units, "attrs": a})
        return rows

    with _open_checked(p) as fh:
        try:
            children = walk(fh)
        except H5_DAMAGE as exc:
            raise KsError(f"damaged artifact ({damage(exc)})", p) from None
    return {"path": str(p), "attrs": json.loads(json.dumps(header, default=json_default)), "children": children}



__all__ = ["describe_artifact", "read_artifact", "read_header", "write_artifact"]
