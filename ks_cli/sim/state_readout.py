"""The robot's sensed state read out of MuJoCo in one pass: encoders and forward kinematics.

`StateReadout(data, handles).read()` copies, every control step, what the observation carries
from the simulated state: the arm and hand encoders, the hand's encoder velocities, the pads'
positions and rotations and the palm's pose (in MuJoCo, the site poses of the measured posture:
a real robot computes them by forward kinematics of its encoders). One compiled pass fills one
new buffer, and the quantities are views of it: one allocation a step instead of one per
quantity, and none of numpy's per-gather overhead.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba import njit


class SensedState(NamedTuple):
    """One read-out (views of one new buffer; units: rad, rad/s, m)."""

    arm_q: np.ndarray       # (7,)
    hand_q: np.ndarray      # (J,)
    hand_qdot: np.ndarray   # (J,)
    pad_pos: np.ndarray     # (P, 3) world
    pad_rot: np.ndarray     # (P, 3, 3) pad -> world
    palm_pos: np.ndarray    # (3,)
    palm_rot: np.ndarray    # (3, 3)


@njit(cache=True)
def _read(qpos: np.ndarray, qvel: np.ndarray, site_xpos: np.ndarray, site_xmat: np.ndarray, arm_qpos: np.ndarray,
          hand_qpos: np.ndarray, hand_dof: np.ndarray, pad_sites: np.ndarray, palm_site: int, out: np.ndarray) -> None:
    """Copy the read-out's quantities into ``out`` in `SensedState`'s order."""
    k = 0
    for i in arm_qpos:
        out[k] = qpos[i]
        k += 1
    for i in hand_qpos:
        out[k] = qpos[i]
        k += 1
    for i in hand_dof:
        out[k] = qvel[i]
        k += 1
    for s in pad_sites:
        for c in range(3):
            out[k] = site_xpos[s, c]
            k += 1
    for s in pad_sites:
        for c in range(9):
            out[k] = site_xmat[s, c]
            k += 1
    for c in range(3):
        out[k] = site_xpos[palm_site, c]
        k += 1
    for c in range(9):
        out[k] = site_xmat[palm_site, c]
        k += 1


class StateReadout:
    """The read-out of one ``MjData`` (module docstring); ``handles``: its `RobotHandles`."""

    def __init__(self, data: Any, handles: Any) -> None:
        self._qpos, self._qvel = data.qpos, data.qvel   # views of the data's buffers (fixed for its lifetime)
        self._site_xpos, self._site_xmat = data.site_xpos, data.site_xmat
        h = handles
        self._ids = tuple(np.ascontiguousarray(np.asarray(a, dtype=np.int64))
                          for a in (h.arm_qpos, h.hand_qpos, h.hand_dof, h.pad_sites))
        self._palm = int(h.palm_site)
        n_arm, J, P = self._ids[0].size, self._ids[1].size, self._ids[3].size
        ends = np.cumsum([n_arm, J, J, 3 * P, 9 * P, 3, 9])
        self.size = int(ends[-1])
        a, b, c, d, e, f, g = (int(x) for x in ends)
        self._P = P
        self._slices = (slice(0, a), slice(a, b), slice(b, c), slice(c, d), slice(d, e), slice(e, f), slice(f, g))

    def read(self) -> SensedState:
        """The state now, in a new buffer."""
        buf = np.empty(self.size)
        _read(self._qpos, self._qvel, self._site_xpos, self._site_xmat, *self._ids, self._palm, buf)
        s, P = self._slices, self._P
        return SensedState(buf[s[0]], buf[s[1]], buf[s[2]], buf[s[3]].reshape(P, 3), buf[s[4]].reshape(P, 3, 3),
                           buf[s[5]], buf[s[6]].reshape(3, 3))
