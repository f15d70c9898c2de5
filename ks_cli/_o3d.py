"""The one place that imports Open3D.

Open3D's wheel links against ``libusb-1.0.so.0``, which a bare machine lacks. The PyPI package
``libusb-package`` ships the library; it is loaded globally before the first ``import open3d``
so that the dynamic linker finds it. Everything in ``ks`` gets Open3D with
``from ks_cli._o3d import o3d``.
"""

from __future__ import annotations

import ctypes
import os


def _preload_libusb() -> None:
    try:
        import libusb_package
    except ImportError:  # a system libusb may still be there
        return
    path = libusb_package.get_library_path()
    if path is not None and os.path.exists(str(path)):
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


_preload_libusb()

import open3d as o3d  # noqa: E402

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

__all__ = ["o3d"]
