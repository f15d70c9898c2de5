"""Cartesian palm motions of an episode: `PalmPath`, a minimum-jerk path between two palm poses.

The position follows the minimum-jerk profile ``s(u)`` (`ks_cli.control.synergy.min_jerk`) on
the straight line, the orientation the spherical interpolation of the end quaternions
(`ks_cli.control.ik.slerp_quat`) at the same ``s``; with an object held, its centre follows the
line while the hand turns about it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ks_cli.control.ik import slerp_quat
from ks_cli.control.synergy import min_jerk
from ks_cli.transforms import quat_to_matrix

MIN_JERK_EPS = 1e-9


@njit(cache=True)
def palm_path_at(p0: np.ndarray, q0: np.ndarray, p1: np.ndarray, q1: np.ndarray, duration: float,
                 offset: np.ndarray, held: bool, t: float, p: np.ndarray, R: np.ndarray, accel: np.ndarray) -> float:
    """The palm pose at time ``t`` of the path into ``p`` (3,) and ``R`` (3, 3), the commanded Cartesian
    acceleration of the line into ``accel`` (3,) (m/s^2); returns the progress ``u = t / duration``
    (module docstring; ``offset``: the held object's centre in the palm frame, used when ``held``)."""
    T_ = max(duration, MIN_JERK_EPS)
    u = t / T_
    s = min_jerk(u)
    R[:] = quat_to_matrix(slerp_quat(q0, q1, s))
    uc = min(max(u, 0.0), 1.0)
    sdd = (60 * uc - 180 * uc * uc + 120 * math.pow(uc, 3.0)) / (T_ * T_)   # s''(t) of the min-jerk profile
    accel[:] = sdd * (p1 - p0)
    if not held:
        p[:] = p0 + s * (p1 - p0)
        return u
    c0 = p0 + quat_to_matrix(q0) @ offset
    c1 = p1 + quat_to_matrix(q1) @ offset
    p[:] = c0 + s * (c1 - c0) - R @ offset
    return u


@dataclass
class PalmPath:
    """A palm motion from (p0, q0) to (p1, q1) (quaternions w-first) over ``duration`` seconds.

    With ``offset`` (a palm-frame vector from the palm to the held object's centre) the object's
    centre moves on the straight line while the hand turns about it (no swing of the object)."""

    p0: np.ndarray
    q0: np.ndarray
    p1: np.ndarray
    q1: np.ndarray
    duration: float
    offset: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._off = np.zeros(3) if self.offset is None else np.asarray(self.offset, dtype=float)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """``(p, R, u, accel)`` at ``t`` (`palm_path_at`; new arrays)."""
        p, R, accel = np.empty(3), np.empty((3, 3)), np.empty(3)
        u = palm_path_at(self.p0, self.q0, self.p1, self.q1, float(self.duration), self._off, self.offset is not None,
                         float(t), p, R, accel)
        return p, R, u, accel
