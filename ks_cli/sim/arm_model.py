"""The robot's own kinematic model: the palm's pose and Jacobian at an arm posture.

`ArmModel.palm_fk(q)` evaluates the compiled model's kinematics on a private, kinematics-only
``MjData`` (never the simulated state): what a real robot computes from its URDF and its encoder
readings. The policy plans and runs its IK on it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit


class ArmModel:
    """Forward kinematics and the arm Jacobian of the palm site (module docstring)."""

    def __init__(self, model: Any, handles: Any) -> None:
        import mujoco

        self.model, self.h = model, handles
        self._dkin = mujoco.MjData(model)
        # views of its buffers (fixed for its lifetime): one attribute read each instead of one per call
        self._qpos, self._site_xpos, self._site_xmat = self._dkin.qpos, self._dkin.site_xpos, self._dkin.site_xmat
        self._jp = np.zeros((3, model.nv))
        self._jr = np.zeros((3, model.nv))
        self._cols = np.ascontiguousarray(np.asarray(handles.arm_dof, dtype=np.int64))   # the arm's Jacobian columns
        self._n_arm = int(self._cols.size)

    def palm_fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Palm position (3,), rotation (3, 3) (world) and its arm Jacobian (6, 7) ``[J_v; J_w]`` at ``q``."""
        import mujoco

        dk, m = self._dkin, self.model
        self._qpos[self.h.rows.arm_qpos] = q
        mujoco.mj_kinematics(m, dk)
        mujoco.mj_comPos(m, dk)
        site = self.h.palm_site
        mujoco.mj_jacSite(m, dk, self._jp, self._jr, site)
        p, R, J = np.empty(3), np.empty((3, 3)), np.empty((6, self._n_arm))
        _palm_outputs(self._site_xpos, self._site_xmat, self._jp, self._jr, site, self._cols, p, R, J)
        return p, R, J


@njit(cache=True)
def _palm_outputs(site_xpos: np.ndarray, site_xmat: np.ndarray, jp: np.ndarray, jr: np.ndarray, site: int,
                  cols: np.ndarray, p: np.ndarray, R: np.ndarray, J: np.ndarray) -> None:
    """The site's position ``p`` (3,) and rotation ``R`` (3, 3), and ``J = [jp; jr]`` of the arm's
    Jacobian columns ``cols`` (6, n), copied out of the kinematics data."""
    for c in range(3):
        p[c] = site_xpos[site, c]
        for k in range(3):
            R[c, k] = site_xmat[site, 3 * c + k]
    for k in range(cols.shape[0]):
        for r in range(3):
            J[r, k] = jp[r, cols[k]]
            J[3 + r, k] = jr[r, cols[k]]
