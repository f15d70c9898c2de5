"""Read-only, lazy access to foreign (non-``ks``) HDF5 files such as robomimic logs."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.artifacts.h5tree import H5_DAMAGE, damage, decode_str, h5py_module, read_attrs
from ks_cli.errors import KsError

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


class ForeignHdf5:
    """Read-only, lazy view of an open foreign (non-``ks``) HDF5 file; see `open_foreign_hdf5`.

    Every ``name`` is a path from the root (``"data/demo_0/obs/qpos"``; ``"/"`` is the root).
    Only what is asked for is read: `keys`, `shape` and `ndim` read metadata, `read` reads one
    dataset. What the HDF5 library raises on damaged content or a missing name (`H5_DAMAGE`:
    ``OSError``, ``RuntimeError``, ``KeyError``, ...) becomes a `KsError` naming the file and the
    object; asking a group for a dataset's shape is a ``TypeError`` the caller names.
    """

    def _guard(self, name: str, fn: Any) -> Any:
        try:
            return fn()
        except H5_DAMAGE as exc:
            if isinstance(exc, TypeError) and "is a group, not a dataset" in str(exc):
                raise
            raise KsError(f"damaged or missing HDF5 object '{name}' ({damage(exc)})", self.path) from None

    def __init__(self, fh: Any, path: Path) -> None:
        self._fh = fh
        self.path = path
        self._attrs: dict[str, dict[str, Any]] = {}

    def has(self, name: str) -> bool:
        """Whether a group or dataset ``name`` exists."""
        return bool(self._guard(name, lambda: name in self._fh))

    def is_group(self, name: str) -> bool:
        """Whether ``name`` exists and is a group."""
        return bool(self._guard(name, lambda: name in self._fh and isinstance(self._fh[name], h5py_module().Group)))

    def keys(self, name: str = "/") -> list[str]:
        """The member names of group ``name``, in the file's order."""
        return self._guard(name, lambda: list(self._fh[name].keys()))

    def attrs(self, name: str = "/") -> dict[str, Any]:
        """The attributes of ``name``, decoded as `read_artifact` does (``str``, lists, numbers, arrays)."""
        if name not in self._attrs:
            self._attrs[name] = self._guard(name, lambda: read_attrs(self._fh[name]))
        return dict(self._attrs[name])

    def _dataset(self, name: str) -> Any:
        item = self._guard(name, lambda: self._fh[name])
        if not hasattr(item, "shape"):
            raise TypeError(f"'{name}' is a group, not a dataset")
        return item

    def shape(self, name: str) -> tuple[int, ...]:
        """The shape of dataset ``name`` (no data read); a group is a `TypeError`."""
        return self._guard(name, lambda: tuple(self._dataset(name).shape))

    def ndim(self, name: str) -> int:
        """The number of dimensions of dataset ``name`` (no data read); a group is a `TypeError`."""
        return self._guard(name, lambda: int(self._dataset(name).ndim))

    def read(self, name: str) -> np.ndarray:
        """The whole of dataset ``name`` (0-d for a scalar)."""
        return self._guard(name, lambda: np.asarray(self._fh[name][()]))

    def ks_kind(self) -> str | None:
        """The ``ks_artifact`` kind when the file is in fact a ``ks`` artifact, else None."""
        def kind() -> str | None:
            if "ks_artifact" not in self._fh.attrs:
                return None
            return decode_str(self._fh.attrs["ks_artifact"])
        return self._guard("/", kind)


@contextmanager
def open_foreign_hdf5(path: str | Path) -> Iterator[ForeignHdf5]:
    """Open a foreign (non-``ks``) HDF5 file read-only, e.g. a robomimic log.

    Parameters
    ----------
    path : the file.

    Yields
    ------
    ForeignHdf5
        A lazy view, valid inside the ``with`` block (the file is closed on leaving it).

    Raises
    ------
    KsError
        Naming the file when it is missing, a folder, unreadable, without the HDF5 signature, or
        refused by the HDF5 library (truncated or damaged).
    """
    p = Path(path)
    if not p.exists():
        raise KsError("no such file", p)
    if p.is_dir():
        raise KsError("is a folder, not an HDF5 file", p)
    try:
        with p.open("rb") as fh:
            magic = fh.read(len(HDF5_SIGNATURE))
    except OSError as exc:
        raise KsError(f"cannot read the file ({exc.strerror or exc})", p) from None
    if magic != HDF5_SIGNATURE:
        raise KsError("not an HDF5 file (bad signature: truncated or another format)", p)
    try:
        h5 = h5py_module().File(p, "r")
    except H5_DAMAGE:
        raise KsError("not a readable HDF5 file (truncated or damaged)", p) from None
    try:
        yield ForeignHdf5(h5, p)
    finally:
        h5.close()


__all__ = ["HDF5_SIGNATURE", "ForeignHdf5", "open_foreign_hdf5"]
