"""Versioned HDF5 artifacts: the only package of ``ks`` that touches HDF5 (h5py).

Layout (see ``docs/artifacts.md``): every file carries the root attributes

``ks_artifact``     the kind (``demos``, ``synergy_model``, ...)
``schema_version``  integer, per kind (`SCHEMA_VERSIONS`)
``ks_version``      the version of ``ks`` that wrote it
``created_utc``     ISO-8601 time stamp
``config``          JSON of the parameters used
``inputs``          JSON list of ``{"path", "sha256"}`` of the inputs
``seed``            the seed of every random step (JSON; ``null`` when nothing was random)

The content is a *tree*: a nested ``dict`` whose values are

* ``dict`` -- an HDF5 group;
* a numpy array, a number, a string or a list of strings -- a dataset;
* `Dataset` -- a dataset with ``units`` and other attributes;

and whose special key ``"@attrs"`` holds the attributes of that group. Attribute values are
numbers, strings, lists of numbers or strings, or anything JSON-able (stored as JSON text and
decoded on read).

`read_artifact` returns the same shape: numpy arrays (Python scalars for 0-d datasets,
``str`` / ``list[str]`` for string datasets), ``"@attrs"`` per group, and ``"@units"`` /
``"@dattrs"`` dictionaries mapping a dataset's name to its units / other attributes.

Writes are atomic: the file is written to a temporary file in the same folder, flushed to
disk, then renamed over the target, so an interrupted write never leaves a half-written
artifact, and an existing artifact is only replaced with ``force=True``. The new file gets the
mode a plain ``open(path, "w")`` would give it under the current umask (e.g. ``-rw-r--r--``
under umask 022), or, when it replaces an artifact, the old file's mode.

Foreign (non-``ks``) HDF5 files such as robomimic logs are read through `open_foreign_hdf5`, a
lazy, read-only view, so that no other module imports ``h5py``.

Modules: `schema` (kinds, versions, `Dataset`, `Artifact`), `files` (input digests, output checks,
modes), `h5tree` (the HDF5 codec of trees and attributes), `store` (`write_artifact`,
`read_artifact`, `read_header`, `describe_artifact`), `foreign` (`open_foreign_hdf5`). Every public
name is re-exported here: import from ``ks_cli.artifacts``.
"""

from ks_cli.artifacts.files import check_output, current_umask, file_sha256, input_record
from ks_cli.artifacts.foreign import HDF5_SIGNATURE, ForeignHdf5, open_foreign_hdf5
from ks_cli.artifacts.h5tree import H5_DAMAGE, json_default
from ks_cli.artifacts.schema import LIBVER, ROOT_ATTRS, SCHEMA_VERSIONS, Artifact, Dataset
from ks_cli.artifacts.store import describe_artifact, read_artifact, read_header, write_artifact

__all__ = ["H5_DAMAGE", "HDF5_SIGNATURE", "LIBVER", "ROOT_ATTRS", "SCHEMA_VERSIONS", "Artifact", "Dataset", "ForeignHdf5",
           "check_output", "current_umask", "describe_artifact", "file_sha256", "input_record", "json_default",
           "open_foreign_hdf5", "read_artifact", "read_header", "write_artifact"]
