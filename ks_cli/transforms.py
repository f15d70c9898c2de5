"""Rotations in the conventions of ``ks`` (quaternions w-first, as MuJoCo).

One place for the conversions every stage needs (perception poses, the MJCF builder, the arm
controller). The arithmetic is MuJoCo's own (``mju_mat2Quat``, ``mju_quat2Mat``,
``mju_axisAngle2Quat``): C code, microseconds per call, fast enough for the control loop.
"""

from __future__ import annotations

import mujoco
import numpy as np


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (3, 3)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q if q[0] >= 0 else -q


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (4,) ``(w, x, y, z)`` (normalised first)."""
    qn = np.asarray(q, dtype=float)
    qn = qn / np.linalg.norm(qn)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, qn)
    return R.reshape(3, 3)


def matrix_from_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) of ``angle`` (rad) about ``axis`` (3,) (normalised first)."""
    a = np.asarray(axis, dtype=float)
    q = np.empty(4)
    mujoco.mju_axisAngle2Quat(q, a / np.linalg.norm(a), float(angle))
    return matrix_from_quat_wxyz(q)


def matrix_from_rotation_vector(rv: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector (3,) (axis times angle, rad)."""
    rv = np.asarray(rv, dtype=float)
    angle = float(np.linalg.norm(rv))
    return np.eye(3) if angle < 1e-12 else matrix_from_axis_angle(rv, angle)


def yaw_quat_wxyz(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` (rad) about the z axis."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])
