"""The robot's own kinematic model: the palm's pose and Jacobian at an arm posture.

`ArmModel.palm_fk(q)` evaluates the compiled model's kinematics on a private, kinematics-only
``MjData`` (never the simulated state): what a real robot computes from its URDF and its encoder
readings. The policy plans and runs its IK on it.
"""

from __future__ import annotations

from typing import Any

import numpy as np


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
        self._n_arm = int(np.asarray(handles.arm_dof).size)

    def palm_fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Palm position (3,), rotation (3, 3) (world) and its arm Jacobian (6, 7) ``[J_v; J_w]`` at ``q``."""
        import mujoco

        dk, m = self._dkin, self.model
        self._qpos[self.h.rows.arm_qpos] = q
        mujoco.mj_kinematics(m, dk)
        mujoco.mj_comPos(m, dk)
        site = self.h.palm_site
        mujoco.mj_jacSite(m, dk, self._jp, self._jr, site)
        cols = self.h.rows.arm_dof   # the arm's Jacobian columns (a slice where they can be)
        J = np.empty((6, self._n_arm))
        J[:3] = self._jp[:, cols]
        J[3:] = self._jr[:, cols]
        return self._site_xpos[site].copy(), self._site_xmat[site].reshape(3, 3).copy(), J
