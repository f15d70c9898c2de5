"""What the fingertip sensors say about the held object, from sensed data only (numpy and numba; no
simulator): the readings in estimated contact frames, the load they carry, and the normal force the
object's weight and inertia need.

* `contact_frame_forces` / `sensed_contact_forces`: the pads' readings as ``[F_n, |F_t|, 0]`` in the
  frame from each pad towards the object's estimated centre (the surface normal of a round object);
  the tactile regulators (Eq. 11, `ks_cli.control.grasp`, `ks_cli.control.slip`) take these.
* `sensed_load`: the sum of the readings turned to the world: the load the grasp carries (the
  squeezing forces cancel in it).
* `wrench_need`: Eq. 11's ``pinv(G) w`` of the class's nominal mass and the commanded acceleration
  at the pads' forward-kinematics positions, as a normal force per contact.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from ks_cli.control.grasp import inertial_squeeze, to_contact_frames

if TYPE_CHECKING:
    from ks_cli.control.synergy import ObjectPrior


def contact_frame_forces(readings_world: np.ndarray, pad_pos: np.ndarray, centre_est: np.ndarray) -> np.ndarray:
    """Sensed pad forces (world, (n, 3)) in estimated contact frames: rows ``[F_n, |F_t|, 0]``
    along the direction from each pad to the object's estimated centre (the surface normal of a
    round object), so that a pad touching with its edge still gets a meaningful friction cone."""
    normals = np.asarray(centre_est, dtype=float)[None, :] - np.asarray(pad_pos, dtype=float)
    return to_contact_frames(readings_world, normals)


@njit(cache=True)
def sensed_contact_forces(tactile: np.ndarray, pad_rot: np.ndarray, pad_pos: np.ndarray, idx: np.ndarray,
                          centre_est: np.ndarray, out: np.ndarray) -> None:
    """`contact_frame_forces` of the pads ``idx`` (n,) from their readings ``[normal, t1, t2]`` (P, 3),
    rotations (P, 3, 3) and positions (P, 3), into ``out`` (n, 3): each reading turned to the world
    (``R [t1, t2, normal]``) and expressed in the frame towards ``centre_est`` (the control step's path)."""
    n = idx.shape[0]
    fw = np.empty((n, 3))
    nrm = np.empty((n, 3))
    for k in range(n):
        p = idx[k]
        fn, t1, t2 = tactile[p, 0], tactile[p, 1], tactile[p, 2]
        for r in range(3):
            fw[k, r] = pad_rot[p, r, 0] * t1 + pad_rot[p, r, 1] * t2 + pad_rot[p, r, 2] * fn
            nrm[k, r] = centre_est[r] - pad_pos[p, r]
    out[:] = to_contact_frames(fw, nrm)


@njit(cache=True)
def sensed_load(tactile: np.ndarray, pad_rot: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The load (N, world (3,)) the pads ``idx`` carry: the sum of their readings ``[normal, t1, t2]``
    turned to the world (``R [t1, t2, normal]``); internal (squeezing) forces cancel in it."""
    sx, sy, sz = 0.0, 0.0, 0.0
    for p in idx:
        fn, t1, t2 = tactile[p, 0], tactile[p, 1], tactile[p, 2]
        sx += pad_rot[p, 0, 0] * t1 + pad_rot[p, 0, 1] * t2 + pad_rot[p, 0, 2] * fn
        sy += pad_rot[p, 1, 0] * t1 + pad_rot[p, 1, 1] * t2 + pad_rot[p, 1, 2] * fn
        sz += pad_rot[p, 2, 0] * t1 + pad_rot[p, 2, 1] * t2 + pad_rot[p, 2, 2] * fn
    out = np.empty(3)
    out[0], out[1], out[2] = sx, sy, sz
    return out


_NO_ACCEL = np.zeros(3)   # wrench_need without a commanded acceleration: the weight alone


def wrench_need(pad_pos: np.ndarray, centre_est: np.ndarray, prior: ObjectPrior, accel: np.ndarray | None,
                margin_target: float) -> float:
    """Normal force per contact (N) that the object's weight and inertia need (pinv(G) w), from
    sensed data only: pads by forward kinematics, the estimated object centre, the class's
    nominal mass and friction (`ks_cli.control.grasp.inertial_squeeze`); no pads: 0."""
    pads = np.ascontiguousarray(pad_pos, dtype=float).reshape(-1, 3)
    if pads.shape[0] == 0:
        return 0.0
    a = _NO_ACCEL if accel is None else np.ascontiguousarray(accel, dtype=float).reshape(3)
    return inertial_squeeze(pads, np.ascontiguousarray(centre_est, dtype=float).reshape(3), float(prior.mass), a,
                            float(prior.friction), float(margin_target))
