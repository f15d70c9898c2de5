"""Independent units of work (trials, scenes, files) on a local pool or an existing Dask cluster.

`UnitPool.map` runs ``fn(item, **shared)`` for every item and returns the results **in item
order**, whatever finished first:

* ``scheduler=None``: on this machine, in-process for ``workers=1``, else joblib (``loky``
  processes), as before;
* ``scheduler="tcp://HOST:PORT"`` or the path of a Dask scheduler file: on an existing Dask
  cluster through ``distributed.Client`` (Dask's own client, scheduler and workers). The
  ``shared`` arguments (configs, model arrays: never open files) are one task's value that every unit
  takes; each unit is one task. A worker that dies mid-run has its tasks (the shared one too) re-run
  elsewhere by the scheduler. An unreachable scheduler, or one that goes away, is a `KsError` (exit
  2); the units finished so far stay in the checkpoint.

A unit's randomness comes from its item (e.g. the trial index and the master seed), never from
where or when it runs, so the results are bit-identical on the pool and on the cluster.

Checkpoint (``checkpoint=<folder>``): each finished unit is written atomically (one small HDF5
artifact per unit via `ks_cli.artifacts`, no pickles) into the folder, with ``manifest.json``
holding a fingerprint of the run. ``resume=True`` reads the finished units back and runs only the
others; a checkpoint of another run (other fingerprint) is refused, and so is an existing one
without ``resume``. The caller removes the folder (`discard_checkpoint`) once its artifact is
written.

Progress: with ``progress=True`` a rich bar on stderr shows done / total, elapsed time, the
estimated time left and an optional note (e.g. the running success count).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ks_cli.artifacts.files import target_mode
from ks_cli.errors import KsError

CHECKPOINT_SUFFIX = ".ckpt"
MANIFEST = "manifest.json"


def checkpoint_for(out: str | Path) -> Path:
    """The checkpoint folder of an output artifact: ``<out>.ckpt`` beside it."""
    p = Path(out)
    return p.with_name(p.name + CHECKPOINT_SUFFIX)


def discard_checkpoint(folder: str | Path | None) -> None:
    """Remove a checkpoint folder (after the artifact it was for has been written)."""
    if folder is not None and Path(folder).is_dir():
        shutil.rmtree(folder, ignore_errors=True)


# ----------------------------------------------------------------------------- codecs of finished units


def save_flat(path: Path, result: Mapping[str, Any]) -> None:
    """Default codec: a flat dict of numbers, booleans, strings and arrays as one artifact."""
    from ks_cli.artifacts import write_artifact

    write_artifact(path, "checkpoint_unit", {str(k): v for k, v in result.items()}, force=True)


def load_flat(path: Path) -> dict[str, Any]:
    """Inverse of `save_flat` (values come back as Python scalars, str or numpy arrays)."""
    from ks_cli.artifacts import read_artifact

    tree = read_artifact(path, "checkpoint_unit").tree
    return {k: v for k, v in tree.items() if not k.startswith("@")}


@dataclass(frozen=True)
class Codec:
    """How a unit's result is written to / read from its checkpoint file."""

    save: Callable[[Path, Any], None] = save_flat
    load: Callable[[Path], Any] = load_flat


# ----------------------------------------------------------------------------- checkpoint


class Checkpoint:
    """Finished units of one run in a folder (see the module docstring).

    An existing folder is resumed only with ``resume`` and only when its manifest is this run's.
    Otherwise it is refused, and the message says whether it matches the present run; with
    ``discard_stale`` (``--force``: the user asked to replace the output) a folder that does *not*
    match (another configuration, or no readable manifest) is removed with a warning on stderr
    that names it. A matching one is never discarded: its finished units are work that
    ``--resume`` continues.
    """

    def __init__(self, folder: str | Path, fingerprint: Mapping[str, Any], n: int, codec: Codec, resume: bool,
                 *, discard_stale: bool = False) -> None:
        self.folder = Path(folder)
        self.codec = codec
        self.n = n
        manifest = {"fingerprint": json.loads(json.dumps(dict(fingerprint), default=str)), "n_units": n}
        mpath = self.folder / MANIFEST
        if self.folder.exists():
            try:
                old = json.loads(mpath.read_text(encoding="utf-8"))
            except (OSError, ValueError, UnicodeDecodeError):
                old = None
            matches = old == manifest
            if not matches and discard_stale:
                what = "has no readable manifest.json" if old is None else "is of another configuration"
                print(f"warning: {self.folder}: discarded the checkpoint of an interrupted run, which {what} "
                      f"(--force)", file=sys.stderr, flush=True)
                shutil.rmtree(self.folder)
            elif not matches:
                what = ("has no readable manifest.json" if old is None else
                        "is of another configuration (other options, seed or inputs)")
                raise KsError(f"a checkpoint of an interrupted run exists and {what}; pass --force to discard it "
                              "and start over, or delete the folder", self.folder)
            elif not resume:
                k = sum(1 for i in range(n) if self.unit_path(i).is_file())
                raise KsError(f"a checkpoint of an interrupted run of this configuration exists ({k} of {n} units "
                              "finished); pass --resume to continue it, or delete the folder to start over",
                              self.folder)
        if not self.folder.exists():
            parent = self.folder.parent
            if not parent.is_dir():
                raise KsError("output folder does not exist", parent)
            self.folder.mkdir()
            atomic_write_text(mpath, json.dumps(manifest, indent=2))

    def unit_path(self, index: int) -> Path:
        return self.folder / f"unit_{index:06d}.h5"

    def finished(self) -> dict[int, Any]:
        """The units already finished (index -> result); unreadable unit files are run again."""
        done: dict[int, Any] = {}
        for i in range(self.n):
            p = self.unit_path(i)
            if p.is_file():
                try:
                    done[i] = self.codec.load(p)
                except KsError:
                    p.unlink(missing_ok=True)   # a damaged unit is simply recomputed
        return done

    def save(self, index: int, result: Any) -> None:
        self.codec.save(self.unit_path(index), result)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder, fsync, rename), with the
    permissions of the file it replaces or, for a new file, those of a plain ``open(path, "w")``."""
    mode = target_mode(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)   # mkstemp makes it 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ----------------------------------------------------------------------------- progress


class _Progress:
    """A rich progress bar on stderr (or nothing)."""

    def __init__(self, enabled: bool, description: str, total: int, done: int) -> None:
        self.bar = None
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                            TextColumn("eta"), TimeRemainingColumn(), TextColumn("{task.fields[note]}"),
                            console=Console(stderr=True), transient=True)
        self.bar.start()
        self.task = self.bar.add_task(description, total=total, completed=done, note="")

    def advance(self, note: str = "") -> None:
        if self.bar is not None:
            self.bar.update(self.task, advance=1, note=note)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def progress_enabled(json_out: bool) -> bool:
    """Show a progress bar only when stderr is a terminal and the command prints no JSON."""
    return not json_out and sys.stderr.isatty()


# ----------------------------------------------------------------------------- the pool


def _indexed(fn: Callable[..., Any], index: int, item: Any, shared: Mapping[str, Any]) -> tuple[int, Any]:
    return index, fn(item, **shared)


def _dask_call(fn: Callable[..., Any], item: Any, shared: Mapping[str, Any]) -> Any:
    return fn(item, **shared)


def parse_scheduler(value: str | None) -> str | None:
    """Check ``--scheduler``: ``tcp://HOST:PORT`` (any Dask comm address) or an existing scheduler file."""
    if value is None:
        return None
    v = value.strip()
    if "://" in v:
        return v
    p = Path(v)
    if not p.is_file():
        raise KsError("--scheduler is neither an address like tcp://HOST:PORT nor an existing Dask scheduler file",
                      p)
    return str(p)


@dataclass
class UnitPool:
    """Where and how independent units run (see the module docstring).

    Attributes
    ----------
    workers : local processes when ``scheduler`` is None (1: in this process).
    scheduler : ``tcp://HOST:PORT`` or a scheduler-file path of an existing Dask cluster.
    checkpoint : folder of finished units (None: no checkpoint).
    resume : continue from an existing checkpoint.
    discard_stale : remove a checkpoint of another run (``--force``) instead of refusing it (`Checkpoint`).
    progress : show a rich progress bar on stderr.
    description : the bar's label.
    connect_timeout : seconds to wait for the scheduler.
    """

    workers: int = 1
    scheduler: str | None = None
    checkpoint: Path | None = None
    resume: bool = False
    discard_stale: bool = False
    progress: bool = False
    description: str = "units"
    connect_timeout: float = 10.0

    def map(self, fn: Callable[..., Any], items: Sequence[Any], *, shared: Mapping[str, Any] | None = None,
            fingerprint: Mapping[str, Any] | None = None, codec: Codec | None = None,
            note: Callable[[list[Any]], str] | None = None) -> list[Any]:
        """``[fn(item, **shared) for item in items]``, computed as configured.

        ``fn`` must be a module-level function (it is sent to other processes). ``fingerprint``
        identifies the run in the checkpoint (options, seed, input digests); ``codec`` writes
        and reads a unit's result (default: a flat dict of scalars); ``note(results_so_far)``
        is shown beside the progress bar.
        """
        items = list(items)
        shared = dict(shared or {})
        ckpt = None
        done: dict[int, Any] = {}
        if self.checkpoint is not None:
            ckpt = Checkpoint(self.checkpoint, fingerprint or {}, len(items), codec or Codec(), self.resume,
                              discard_stale=self.discard_stale)
            done = ckpt.finished()
        todo = [i for i in range(len(items)) if i not in done]
        bar = _Progress(self.progress, self.description, len(items), len(done))

        def finish(i: int, result: Any) -> None:
            done[i] = result
            if ckpt is not None:
                ckpt.save(i, result)
            bar.advance(note(list(done.values())) if note else "")

        try:
            if not todo:
                pass
            elif self.scheduler is not None:
                self._run_dask(fn, items, todo, shared, finish)
            elif self.workers <= 1:
                for i in todo:
                    finish(i, fn(items[i], **shared))
            else:
                from joblib import Parallel, delayed

                gen = Parallel(n_jobs=self.workers, return_as="generator_unordered")(
                    delayed(_indexed)(fn, i, items[i], shared) for i in todo)
                for i, result in gen:
                    finish(i, result)
        finally:
            bar.close()
        return [done[i] for i in range(len(items))]

    def _client(self) -> Any:
        try:
            from distributed import Client
        except ImportError:  # pragma: no cover - a dependency of ks
            raise KsError("--scheduler needs the 'distributed' package (pip install 'dask[distributed]')") from None
        target = self.scheduler
        try:
            if "://" in str(target):
                return Client(target, timeout=self.connect_timeout, set_as_default=False)
            return Client(scheduler_file=target, timeout=self.connect_timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise KsError(f"cannot reach the Dask scheduler ({type(exc).__name__}: {_one_line(exc)})",
                          target) from None

    def _run_dask(self, fn: Callable[..., Any], items: Sequence[Any], todo: list[int], shared: Mapping[str, Any],
                  finish: Callable[[int, Any], None]) -> None:
        from distributed import as_completed

        restore = _quiet_dask_logs()
        try:
            client = self._client()
        except BaseException:
            restore()
            raise
        try:
            try:
                # one task's value, not scattered data: Dask's memory manager keeps one replica of a scattered
                # value, lost for good with its worker; a task's value is recomputed from its spec
                shared_f = client.submit(dict, shared, pure=False) if shared else {}
                # one future per unit; the futures of a dict are passed back as the dict of their values
                index = {}
                futures = []
                for i in todo:
                    f = client.submit(_dask_call, fn, items[i], shared_f, pure=False)
                    index[f.key] = i
                    futures.append(f)
                for f in as_completed(futures, loop=client.loop):
                    if f.status == "error":
                        f.result()          # re-raises the unit's own exception (a KsError stays one)
                    finish(index[f.key], f.result())
                    f.release()
            except KsError:
                raise
            except Exception as exc:
                from distributed.client import FutureCancelledError

                from_cluster = isinstance(exc, (OSError, TimeoutError, FutureCancelledError)) or \
                    type(exc).__module__.startswith(("distributed", "tornado", "asyncio"))
                if not from_cluster:
                    raise
                kept = ("the finished units are kept in the checkpoint; rerun with --resume"
                        if self.checkpoint is not None else "rerun when the cluster is back")
                raise KsError(f"lost the Dask scheduler mid-run ({type(exc).__name__}: {_one_line(exc)}); {kept}",
                              self.scheduler) from None
        finally:
            try:
                client.close(timeout=5)
            except Exception:  # noqa: BLE001 - closing a client whose scheduler is gone
                pass
            restore()


def _quiet_dask_logs() -> Callable[[], None]:
    """Silence the client-side logs of distributed / tornado (their tracebacks on a lost scheduler) while
    ``ks`` reports the problem itself in one line; returns the function putting the levels back."""
    import logging

    names = ["distributed", "tornado", "asyncio"] + [n for n in logging.root.manager.loggerDict
                                                     if n.startswith(("distributed.", "tornado."))]
    old = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(logging.CRITICAL + 1)

    def restore() -> None:
        for n, level in old.items():
            logging.getLogger(n).setLevel(level)

    return restore


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else "no message"


def fingerprint_inputs(paths: Iterable[str | Path]) -> list[dict[str, str]]:
    """Input records (path and sha256) for a checkpoint fingerprint."""
    from ks_cli.artifacts import input_record

    return [input_record(p) for p in paths]


__all__ = ["UnitPool", "Codec", "Checkpoint", "checkpoint_for", "discard_checkpoint", "parse_scheduler",
           "progress_enabled", "save_flat", "load_flat", "fingerprint_inputs"]
