"""File-system side of writing artifacts: input digests, early output checks, permission bits."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from ks_cli.errors import KsError


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            block = fh.read(chunk)
            if not block:
                break
            h.update(block)
    return h.hexdigest()


def input_record(path: str | Path) -> dict[str, str]:
    """``{"path": ..., "sha256": ...}`` of an input file (folders get a digest of their files)."""
    p = Path(path)
    if p.is_dir():
        h = hashlib.sha256()
        for f in sorted(q for q in p.rglob("*") if q.is_file()):
            h.update(str(f.relative_to(p)).encode())
            h.update(file_sha256(f).encode())
        return {"path": str(p), "sha256": h.hexdigest()}
    return {"path": str(p), "sha256": file_sha256(p)}


def check_output(path: str | Path, force: bool) -> Path:
    """Refuse early (before any work) to replace an existing artifact without ``force``."""
    p = Path(path)
    if p.exists() and not force:
        raise KsError("output exists; pass --force to replace it", p)
    if p.exists() and p.is_dir():
        raise KsError("output is a folder, not a file", p)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise KsError("output folder does not exist", parent)
    return p


def current_umask() -> int:
    """The process's umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def target_mode(path: Path) -> int:
    """The permission bits of an artifact written to ``path``: those of the file it replaces
    (``--force``), else those a plain ``open(path, "w")`` gives under the current umask."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        return 0o666 & ~current_umask()



__all__ = ["check_output", "current_umask", "file_sha256", "input_record", "target_mode"]
