"""Kinematics of the simulated Franka Emika Panda arm (pure numpy, no MuJoCo).

The same numbers generate the arm's MJCF (`ks_cli.sim.robot`), so the simulation and these
functions agree to rounding (tested to < 1e-6 m). The Panda's published kinematics use Craig's
*modified* Denavit-Hartenberg convention (Franka Control Interface documentation): the transform
from frame ``i-1`` to frame ``i`` is::

    T_i = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)

with the rows of `PANDA_DH` ``(a, d, alpha)`` and a fixed flange transform ``TransZ(0.107)``.
At ``q = 0`` the flange sits at ``(0.088, 0, 0.926)`` m in the base frame, pointing down.
"""

from __future__ import annotations

import numpy as np

#: Modified DH parameters of the Panda, one row per joint: ``a`` (m), ``d`` (m), ``alpha`` (rad).
PANDA_DH = np.array([
    [0.0, 0.333, 0.0],
    [0.0, 0.0, -np.pi / 2],
    [0.0, 0.316, np.pi / 2],
    [0.0825, 0.0, np.pi / 2],
    [-0.0825, 0.384, -np.pi / 2],
    [0.0, 0.0, np.pi / 2],
    [0.088, 0.0, np.pi / 2],
])
#: Flange offset along joint 7's axis (m).
PANDA_FLANGE_D = 0.107
#: Joint limits (rad), Franka datasheet.
PANDA_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PANDA_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
#: Joint torque limits (N m), Franka datasheet.
PANDA_TORQUE_LIMIT = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Joint velocity limits (rad/s), Franka datasheet.
PANDA_VELOCITY_LIMIT = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
#: Franka's "ready" posture (flange pointing down in front of the robot).
PANDA_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
#: Link masses (kg) of links 1..7 (from Franka's published dynamic identification, rounded).
PANDA_LINK_MASSES = np.array([4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74])

def mdh_transform(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """Modified-DH transform ``RotX(alpha) TransX(a) RotZ(theta) TransZ(d)``, shape (4, 4)."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    ct, st = np.cos(theta), np.sin(theta)
    return np.array([
        [ct, -st, 0.0, a],
        [st * ca, ct * ca, -sa, -d * sa],
        [st * sa, ct * sa, ca, d * ca],
        [0.0, 0.0, 0.0, 1.0],
    ])


def _check_q(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (7,):
        raise ValueError(f"expected 7 arm joint angles, got shape {q.shape}")
    return q


def panda_fk(q: np.ndarray, *, all_frames: bool = False) -> np.ndarray:
    """Flange pose of the Panda in its base frame.

    Parameters
    ----------
    q : array, shape (7,)
        Joint angles (rad).
    all_frames : bool
        Return every frame: joint frames 1..7 then the flange.

    Returns
    -------
    T : array, shape (4, 4), or (8, 4, 4) with ``all_frames``
    """
    q = _check_q(q)
    T = np.eye(4)
    frames = []
    for (a, d, alpha), qi in zip(PANDA_DH, q):
        T = T @ mdh_transform(a, d, alpha, qi)
        frames.append(T)
    flange = T @ mdh_transform(0.0, PANDA_FLANGE_D, 0.0, 0.0)
    frames.append(flange)
    return np.array(frames) if all_frames else flange


def panda_jacobian(q: np.ndarray, tool: np.ndarray | None = None) -> np.ndarray:
    """Geometric Jacobian of the flange (or of a tool point) in the base frame.

    Parameters
    ----------
    q : array, shape (7,)
    tool : array, shape (3,), optional
        Point in the flange frame whose velocity is wanted (default the flange origin).

    Returns
    -------
    J : array, shape (6, 7)
        Rows 0-2 linear velocity (m/s per rad/s), rows 3-5 angular velocity, both in the base
        frame: ``[v; w] = J qdot``.
    """
    frames = panda_fk(q, all_frames=True)
    p = frames[-1][:3, 3].copy()
    if tool is not None:
        p = p + frames[-1][:3, :3] @ np.asarray(tool, dtype=float)
    J = np.zeros((6, 7))
    for i in range(7):
        z = frames[i][:3, 2]
        o = frames[i][:3, 3]
        J[:3, i] = np.cross(z, p - o)
        J[3:, i] = z
    return J
