"""The HDF5 codec of artifact trees: groups, datasets (with units) and attributes (plain or JSON).

`write_tree` / `read_tree` map a nested ``dict`` (see `ks_cli.artifacts`) onto an open h5py group
and back; `write_attrs` / `read_attrs` store numbers, strings and lists of them as plain HDF5
attributes and anything else JSON-able as JSON text, listed in the ``_json_attrs`` attribute.
`H5_DAMAGE` is what h5py raises on damaged files; `damage` words one for an error message.
h5py is imported lazily (`h5py_module`), so that importing ``ks_cli.artifacts`` stays cheap.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.artifacts.schema import Dataset

JSON_LIST_ATTR = "_json_attrs"

#: What h5py raises on a damaged file: OSError / KeyError from the HDF5 library, RuntimeError on a
#: broken B-tree or symbol-table node, AttributeError / TypeError when a damaged link yields no
#: object, ValueError / UnicodeDecodeError on garbled attributes (JSON or strings).
H5_DAMAGE = (OSError, KeyError, ValueError, RuntimeError, AttributeError, TypeError, IndexError, OverflowError,
             UnicodeDecodeError, SystemError)


def damage(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:160]}" if text else type(exc).__name__



def h5py_module():
    """The h5py module, imported on first use."""
    import h5py

    return h5py


def is_json_attr(value: Any) -> bool:
    if value is None or isinstance(value, dict):
        return True
    if isinstance(value, (list, tuple)):
        if len(value) == 0:
            return True
        if all(isinstance(v, str) for v in value):
            return False
        if all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in value):
            return False
        return True
    return False


def json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")


def write_attrs(h5obj: Any, attrs: Mapping[str, Any]) -> None:
    h5py = h5py_module()
    json_keys = []
    for key, value in attrs.items():
        if is_json_attr(value):
            h5obj.attrs[key] = json.dumps(value, default=json_default)
            json_keys.append(key)
        elif isinstance(value, (list, tuple)) and value and isinstance(value[0], str):
            h5obj.attrs.create(key, list(value), dtype=h5py.string_dtype())
        elif isinstance(value, bool):
            h5obj.attrs[key] = np.bool_(value)
        else:
            h5obj.attrs[key] = value
    if json_keys:
        if JSON_LIST_ATTR in h5obj.attrs:
            json_keys = sorted(set(json_keys) | {decode_str(k) for k in np.atleast_1d(h5obj.attrs[JSON_LIST_ATTR])})
        h5obj.attrs.create(JSON_LIST_ATTR, json_keys, dtype=h5py.string_dtype())


def read_attrs(h5obj: Any) -> dict[str, Any]:
    raw = dict(h5obj.attrs)
    json_keys = set()
    if JSON_LIST_ATTR in raw:
        json_keys = {decode_str(k) for k in np.atleast_1d(raw.pop(JSON_LIST_ATTR))}
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key in json_keys:
            out[key] = json.loads(decode_str(value))
        else:
            out[key] = to_python(value)
    return out


def decode_str(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def to_python(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        if value.dtype.kind in ("O", "S", "U"):
            return [decode_str(v) for v in value.ravel()]
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_tree(group: Any, tree: Mapping[str, Any]) -> None:
    h5py = h5py_module()
    for key, value in tree.items():
        if key == "@attrs":
            write_attrs(group, value)
            continue
        if key.startswith("@"):
            raise ValueError(f"reserved key {key!r} in artifact tree")
        if isinstance(value, Mapping):
            write_tree(group.create_group(key), value)
            continue
        units, dattrs = None, {}
        if isinstance(value, Dataset):
            units, dattrs, value = value.units, dict(value.attrs), value.data
        if isinstance(value, str):
            dset = group.create_dataset(key, data=value, dtype=h5py.string_dtype())
        elif isinstance(value, (list, tuple)) and (len(value) > 0 and all(isinstance(v, str) for v in value)):
            dset = group.create_dataset(key, data=list(value), dtype=h5py.string_dtype())
        else:
            arr = np.asarray(value)
            if arr.dtype.kind in ("U", "O"):
                dset = group.create_dataset(key, data=arr.astype(object), dtype=h5py.string_dtype())
            elif arr.ndim >= 1 and arr.size >= 4096:
                dset = group.create_dataset(key, data=arr, compression="gzip", compression_opts=4, shuffle=True)
            else:
                dset = group.create_dataset(key, data=arr)
        if units is not None:
            dset.attrs["units"] = units
        if dattrs:
            write_attrs(dset, dattrs)


def read_tree(group: Any) -> dict[str, Any]:
    h5py = h5py_module()
    out: dict[str, Any] = {}
    attrs = read_attrs(group)
    if attrs:
        out["@attrs"] = attrs
    units: dict[str, str] = {}
    dattrs: dict[str, dict[str, Any]] = {}
    for key, item in group.items():
        if isinstance(item, h5py.Group):
            out[key] = read_tree(item)
            continue
        if item.dtype.kind in ("O", "S"):
            data = item.asstr()[()]
            if isinstance(data, np.ndarray):
                data = [str(v) for v in data.ravel()]
            out[key] = data
        else:
            data = item[()]
            out[key] = data.item() if isinstance(data, np.ndarray) and data.ndim == 0 else (
                data.item() if isinstance(data, np.generic) else data)
        a = read_attrs(item)
        if "units" in a:
            units[key] = str(a.pop("units"))
        if a:
            dattrs[key] = a
    if units:
        out["@units"] = units
    if dattrs:
        out["@dattrs"] = dattrs
    return out



__all__ = ["H5_DAMAGE", "JSON_LIST_ATTR", "damage", "decode_str", "h5py_module", "json_default", "read_attrs",
           "read_tree", "write_attrs", "write_tree"]
