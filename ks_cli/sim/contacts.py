"""World contact forces of MuJoCo's active contacts (the fingertip sensors' and monitors' input).

`contact_forces` returns, for chosen contacts of the current state that have constraint rows, the
force that geom2 receives, in world coordinates: ``frame^T f`` with ``f`` the first three
components of ``mujoco.mj_contactForce`` (normal, tangential 1, tangential 2; the contact frame's
first row is the normal from geom1 to geom2). With elliptic friction cones (the worlds of
`ks_cli.sim.mjcf`) ``mj_contactForce`` is a copy of the contact's ``efc_force`` rows, so the
forces are read from ``efc_force`` directly and rotated in one stacked ``matmul`` (which rounds
as the single ``frame.T @ f`` does: the numbers are bit-for-bit those of the per-contact call);
pyramidal cones, whose forces must be decoded from the pyramid edges, use the per-contact call.

`surface_normals` gives the true inward normals of an object's geom at contact points (the
monitors' friction cones).

`active_contacts` reads the state's contacts once (`ContactState`: the pairs, the forces on
geom2 and the points of every contact with constraint rows) for the consumers of one control
step (the fingertip sensors and the breakage monitor); a contact's force does not depend on
which other contacts are computed with it, so the numbers are those of separate calls.
`ContactState.touching` lists its contacts between a geom set and anything else, from plain
Python lists: a world has a handful of contacts per step, so this is faster than numpy's
per-call overhead, and it runs every control step.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

_ELLIPTIC = 1   # mujoco.mjtCone.mjCONE_ELLIPTIC
_COLS = np.arange(3)
_FEW = 16   # up to this many contacts `active_contacts` runs in Python floats


@dataclass(frozen=True)
class ContactState:
    """The contacts with constraint rows of one state (`active_contacts`), in contact order.

    ``index`` (n,) contact indices into ``data.contact``, ``pairs`` the (geom1, geom2) of each,
    ``force`` (n, 3) the force geom2 receives (world, N), ``normal`` (n,) the contact-frame normal
    component (N), ``pos`` (n, 3) the contact points (m); ``row`` maps a contact index to its row.
    """

    index: list[int]
    pairs: list[tuple[int, int]]
    force: np.ndarray
    normal: np.ndarray
    pos: np.ndarray
    row: dict[int, int]

    @cached_property
    def rows_l(self) -> tuple[list[list[float]], list[float], list[list[float]]]:
        """``force``, ``normal`` and ``pos`` as Python lists (exact), made once for the consumers."""
        return self.force.tolist(), self.normal.tolist(), self.pos.tolist()

    def touching(self, geoms: dict[int, int]) -> list[tuple[int, int, int, int, int]]:
        """The contacts with a geom of ``geoms`` (geom id -> slot): ``(contact index, geom1, geom2,
        slot of geom1 or -1, slot of geom2 or -1)`` in contact order."""
        out = []
        for i, (g1, g2) in zip(self.index, self.pairs):
            k1, k2 = geoms.get(g1, -1), geoms.get(g2, -1)
            if k1 >= 0 or k2 >= 0:
                out.append((i, g1, g2, k1, k2))
        return out


def active_contacts(model: Any, data: Any) -> ContactState:
    """Every contact of the state with constraint rows and its force (one pass, see the module doc).

    The numbers of `contact_forces` of those contacts, computed inline: one read of the contacts'
    ``efc_address`` serves the selection and the force rows."""
    if not data.ncon:
        return ContactState([], [], np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), {})
    con = data.contact   # the state's ncon contacts
    addr = con.efc_address
    idx = [i for i, a in enumerate(addr.tolist()) if a >= 0]   # np.flatnonzero(addr >= 0), for a handful
    if idx and len(idx) <= _FEW and int(model.opt.cone) == _ELLIPTIC:
        return _few_elliptic(data, con, idx, addr)
    sel = np.array(idx, dtype=np.int64)
    if sel.size and int(model.opt.cone) == _ELLIPTIC:
        force, normal = _elliptic_forces(data, con, sel, addr[sel])
    else:
        _, force, normal = contact_forces(model, data, sel, con)
    return ContactState(idx, list(map(tuple, con.geom[sel].tolist())), force, normal, con.pos[sel],
                        {i: j for j, i in enumerate(idx)})


def _few_elliptic(data: Any, con: Any, idx: list[int], addr: np.ndarray) -> ContactState:
    """`active_contacts` of a few contacts with elliptic cones: the first min(dim, 3) rows of each
    contact's ``efc_force`` (the rest 0), gathered as Python floats, turned to the world by the one
    stacked matmul of `_to_world` on operands of the same values and memory layout (so the same
    numbers: the product's last bits depend on the layout), without the fancy-index gathers."""
    a_l, dims = addr.tolist(), con.dim.tolist()
    frames, geoms, pos = con.frame.tolist(), con.geom.tolist(), con.pos.tolist()
    ef = data.efc_force
    f3 = []
    for i in idx:
        a, d = a_l[i], min(dims[i], 3)
        f3.append(ef[a:a + 3].tolist() if d == 3 else ef[a:a + d].tolist() + [0.0] * (3 - d))
    f = np.array(f3, dtype=float)
    R = np.array([frames[i] for i in idx], dtype=float).reshape(-1, 3, 3)
    force = _rotate_to_world(R, f)
    return ContactState(idx, [tuple(geoms[i]) for i in idx], force, f[:, 0].copy(),
                        np.array([pos[i] for i in idx], dtype=float), {i: j for j, i in enumerate(idx)})


def contact_forces(model: Any, data: Any, index: np.ndarray | list[int] | None = None, con: Any = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Force on geom2 (world) of contacts with constraint rows.

    Parameters
    ----------
    index : contact indices into ``data.contact`` (each with ``efc_address >= 0``); default:
        every active contact with constraint rows.
    con : ``data.contact`` when the caller has it.

    Returns
    -------
    index : int array (n,)  the contact indices.
    force : array (n, 3)  force (N) that geom2 receives, world frame (geom1 receives ``-force``).
    normal_force : array (n,)  the contact-frame normal component (N), ``mj_contactForce``'s first.
    """
    import mujoco

    ncon = int(data.ncon)
    con = data.contact if con is None else con
    if index is None:
        index = np.flatnonzero(con.efc_address[:ncon] >= 0) if ncon else []
    idx = np.asarray(index, dtype=int).reshape(-1)
    if not idx.size:
        return np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros(0)
    if int(model.opt.cone) == _ELLIPTIC:
        force, normal = _elliptic_forces(data, con, idx, con.efc_address[idx])
        return idx.copy(), force, normal
    f3 = np.zeros((idx.size, 3))
    f6 = np.zeros(6)
    for j, i in enumerate(idx.tolist()):
        mujoco.mj_contactForce(model, data, i, f6)
        f3[j] = f6[:3]
    return idx.copy(), _to_world(con, idx, f3), f3[:, 0].copy()


def _elliptic_forces(data: Any, con: Any, idx: np.ndarray, addr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World force on geom2 (n, 3) and the normal component (n,) of the contacts ``idx`` (their
    ``efc_address`` ``addr``) with elliptic cones: the first min(dim, 3) rows of each contact's
    ``efc_force`` (normal, tangential 1, 2), gathered at once (copies, so the numbers of a
    per-contact slice)."""
    take = addr[:, None] + _COLS
    dim = con.dim[idx]
    if dim.min() >= 3:   # every contact has friction rows (the worlds' condim 3 / 4 / 6)
        f3 = data.efc_force[take]
    else:
        inside = _COLS < dim[:, None]
        f3 = np.where(inside, data.efc_force[np.where(inside, take, 0)], 0.0)
    return _to_world(con, idx, f3), f3[:, 0].copy()


def _to_world(con: Any, idx: np.ndarray, f3: np.ndarray) -> np.ndarray:
    """``frame^T f`` of the contacts ``idx`` (`_rotate_to_world` of their frames)."""
    return _rotate_to_world(con.frame[idx].reshape(-1, 3, 3), f3)


def _rotate_to_world(frames: np.ndarray, f3: np.ndarray) -> np.ndarray:
    """``frame^T f`` of each contact from C-ordered (n, 3, 3) frames and (n, 3) forces: one stacked
    ``matmul`` (the single product's rounding; its last bits follow the operands' layout)."""
    return np.matmul(frames.transpose(0, 2, 1), f3[:, :, None])[:, :, 0]


def surface_normals(model: Any, data: Any, geom: int, points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Inward surface normals (pad -> object) at contact points on the object's first geom: the
    gradient of the ellipsoid's implicit function for an ellipsoid; the radial direction for a
    sphere; for a cylinder the horizontal radial direction (in the body frame)."""
    R = data.geom_xmat[geom].reshape(3, 3)
    c = data.geom_xpos[geom]
    local = (np.asarray(points, dtype=float) - c) @ R
    gtype = int(model.geom_type[geom])
    size = np.asarray(model.geom_size[geom], dtype=float)
    if gtype == 4:                       # ellipsoid: grad (x/a)^2 + ... = 2 x / a^2
        g = local / (size[None, :3] ** 2)
    elif gtype == 5:                     # cylinder: radial in the body's xy plane
        g = local * np.array([1.0, 1.0, 0.0])
    else:
        g = local
    out = -(g @ R.T)
    n = np.sqrt(np.add.reduce(out * out, axis=1, keepdims=True))   # np.linalg.norm(axis=1)'s arithmetic
    fallback = np.asarray(centre, dtype=float)[None, :] - points
    return np.where(n > 1e-9, out / np.maximum(n, 1e-12), fallback)
