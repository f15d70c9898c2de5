"""Rotations in the conventions of ``ks`` (quaternions w-first, as MuJoCo), via SciPy.

One place for the conversions every stage needs (perception poses, the MJCF builder, the IK),
delegating the arithmetic to ``scipy.spatial.transform.Rotation``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (3, 3)."""
    q = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat(canonical=True, scalar_first=True)
    return np.asarray(q, dtype=float)


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (4,) ``(w, x, y, z)`` (normalised first)."""
    return Rotation.from_quat(np.asarray(q, dtype=float), scalar_first=True).as_matrix()


def yaw_quat_wxyz(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` (rad) about the z axis."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])
