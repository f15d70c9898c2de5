"""World contact forces of MuJoCo's active contacts, all at once (the sensors' and monitors' input).

`contact_forces` returns, for every contact of the current state that has constraint rows, the
force that geom2 receives, in world coordinates: ``frame^T f`` with ``f`` the first three
components of ``mujoco.mj_contactForce`` (normal, tangential 1, tangential 2; the contact frame's
first row is the normal from geom1 to geom2). With elliptic friction cones (the worlds of
`ks_cli.sim.mjcf`) ``mj_contactForce`` is a copy of the contact's ``efc_force`` rows, so the
forces are gathered from ``efc_force`` in one vectorised pass, bit-for-bit the numbers of the
per-contact call (the stacked ``matmul`` rounds as the single one does); pyramidal cones, whose
forces must be decoded from the pyramid edges, use the per-contact call.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def contact_forces(model: Any, data: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Force on geom2 (world) of every active contact with constraint rows.

    Returns
    -------
    index : int array (n,)  contact indices into ``data.contact``.
    geom : int array (n, 2)  the contacts' geom pairs.
    force : array (n, 3)  force (N) that geom2 receives, world frame (geom1 receives ``-force``).
    normal_force : array (n,)  the contact-frame normal component (N), ``mj_contactForce``'s first.
    """
    import mujoco

    ncon = int(data.ncon)
    if not ncon:
        return np.zeros(0, dtype=int), np.zeros((0, 2), dtype=int), np.zeros((0, 3)), np.zeros(0)
    con = data.contact
    adr = np.asarray(con.efc_address[:ncon])
    index = np.flatnonzero(adr >= 0)
    geom = np.asarray(con.geom[:ncon])[index]
    frames = np.asarray(con.frame[:ncon])[index].reshape(-1, 3, 3)
    f3 = np.zeros((index.size, 3))
    if int(model.opt.cone) == int(mujoco.mjtCone.mjCONE_ELLIPTIC):
        dim = np.asarray(con.dim[:ncon])[index]
        efc = np.asarray(data.efc_force)
        a = adr[index]
        for k in range(3):
            use = dim > k
            f3[use, k] = efc[a[use] + k]
    else:
        f6 = np.zeros(6)
        for j, i in enumerate(index):
            mujoco.mj_contactForce(model, data, int(i), f6)
            f3[j] = f6[:3]
    force = np.matmul(frames.transpose(0, 2, 1), f3[:, :, None])[:, :, 0]
    return index, geom, force, f3[:, 0].copy()
