"""Object mechanics: damage (egg, grape) and tray chambers (the squeezable ketchup bottle and its
pour are in `ks_cli.sim.bottle`).

Damage
------
`BreakageMonitor` watches the contact forces on an object's geoms (its body and child bodies)
every step: the contact forces between the object and each other geom are summed (one finger pad
pressing with several contact points is one force), the largest magnitude is the step's
*pair force*, a moving average over ``window_steps`` steps rejects single-step solver spikes,
and the object is broken (egg) or crushed (grape) once that force exceeds ``force_limit`` (N,
from the object's `ObjectSpec`). ``peak_force`` records the largest filtered force seen.

Tray chambers
-------------
`in_chamber` tells whether an object rests in one of a tray's chambers (xy distance to the
chamber centre and height above its floor).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ks_cli.errors import KsError

# ------------------------------------------------------------------------------------ damage


def body_id(model: Any, body: int | str) -> int:
    import mujoco

    if isinstance(body, str):
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        if b < 0:
            raise KsError(f"the MuJoCo model has no body named {body!r}")
        return b
    return int(body)


def subtree_geoms(model: Any, body: int | str) -> np.ndarray:
    """Geom ids of a body and all its descendants, shape (n,)."""
    root = body_id(model, body)
    inside = np.zeros(model.nbody, dtype=bool)
    for b in range(model.nbody):
        node = b
        while node > 0 and node != root:
            node = int(model.body_parentid[node])
        inside[b] = node == root
    return np.flatnonzero(inside[np.asarray(model.geom_bodyid)])


def object_contact_forces(model: Any, data: Any, geoms: np.ndarray, contacts: Any = None, *,
                          slots: dict[int, int] | None = None) -> dict[int, np.ndarray]:
    """Total contact force (3,) (N, world) on the object from each other geom touching it.

    ``geoms`` are the object's geom ids; the result maps the other geom's id to the force the
    object receives from it. ``contacts``: the state's `ks_cli.sim.contacts.active_contacts`
    when the caller has them; ``slots`` ``{geom: 0}`` of ``geoms`` when the caller keeps it.
    """
    from ks_cli.sim.contacts import active_contacts

    out: dict[int, np.ndarray] = {}
    if contacts is None:
        contacts = active_contacts(model, data)
    if slots is None:
        slots = {int(g): 0 for g in np.asarray(geoms).tolist()}
    hits = [h for h in contacts.touching(slots) if (h[3] >= 0) != (h[4] >= 0)]   # the object against another geom
    if not hits:
        return out
    f_on_geom2 = contacts.force[[contacts.row[h[0]] for h in hits]]
    for (_, g1, g2, _, k2), f2 in zip(hits, f_on_geom2):
        if k2 >= 0:
            other, f = int(g1), f2
        else:
            other, f = int(g2), -f2
        out[other] = out[other] + f if other in out else f
    return out


class BreakageMonitor:
    """Detects an egg breaking / a grape being crushed (module docstring).

    Parameters
    ----------
    model : mujoco.MjModel
    object_body : body name or id (its subtree's geoms are the object).
    force_limit : float or None
        N; ``None`` never breaks (the force is still recorded).
    window_steps : int
        Moving-average length (steps) of the pair force before the threshold test.

    Attributes
    ----------
    force : float  filtered pair force now (N).
    peak_force : float  largest filtered force so far (N).
    broken : bool ; broken_time : float (s, ``nan`` while intact).
    """

    def __init__(self, model: Any, object_body: int | str, force_limit: float | None, *, window_steps: int = 3) -> None:
        if force_limit is not None and not (np.isfinite(force_limit) and force_limit > 0):
            raise KsError(f"object force limit must be a positive number of newtons, got {force_limit!r}")
        if window_steps < 1:
            raise KsError(f"window_steps must be >= 1, got {window_steps}")
        self.body = body_id(model, object_body)
        self.geoms = subtree_geoms(model, self.body)
        self._slots = {int(g): 0 for g in self.geoms.tolist()}
        self.force_limit = None if force_limit is None else float(force_limit)
        self.window_steps = int(window_steps)
        self.reset()

    def reset(self) -> None:
        self._hist = np.zeros(self.window_steps)
        self._n = 0
        self.force = 0.0
        self.raw_force = 0.0
        self.peak_force = 0.0
        self.broken = False
        self.broken_time = float("nan")

    def update(self, model: Any, data: Any, contacts: Any = None) -> float:
        """Process the current step; returns the filtered pair force (N). ``contacts``: the
        state's `ks_cli.sim.contacts.active_contacts` when the caller has them."""
        forces = object_contact_forces(model, data, self.geoms, contacts, slots=self._slots)
        self.raw_force = max((math.sqrt(float(f @ f)) for f in forces.values()), default=0.0)
        self._hist[self._n % self.window_steps] = self.raw_force
        self._n += 1
        k = min(self._n, self.window_steps)
        self.force = float(np.add.reduce(self._hist[:k])) / k   # np.mean's arithmetic, without its overhead
        self.peak_force = max(self.peak_force, self.force)
        if not self.broken and self.force_limit is not None and self.force > self.force_limit:
            self.broken = True
            self.broken_time = float(data.time)
        return self.force


# ------------------------------------------------------------------------------------- tray
def in_chamber(obj_pos: np.ndarray, chamber_centres_world: np.ndarray, *, xy_tol: float = 0.01,
               max_height: float = 0.04) -> tuple[bool, int, float]:
    """Whether an object rests in a tray chamber.

    Parameters
    ----------
    obj_pos : array, shape (3,)
        Object centre in the world (m).
    chamber_centres_world : array, shape (n, 3)
        Chamber floor centres in the world (m): ``R_tray @ tray_chamber_centres(spec) + p_tray``.
    xy_tol : float
        Maximum horizontal distance (m) from the chamber centre (1 cm).
    max_height : float
        Maximum height (m) of the object's centre above the chamber floor (resting, not held
        above it).

    Returns
    -------
    (inside, index, distance) : whether it rests in a chamber, the nearest chamber's index and
        its horizontal distance (m).
    """
    c = np.asarray(chamber_centres_world, dtype=float).reshape(-1, 3)
    p = np.asarray(obj_pos, dtype=float)
    d = np.linalg.norm(c[:, :2] - p[:2], axis=1)
    i = int(np.argmin(d))
    dz = p[2] - c[i, 2]
    return bool(d[i] < xy_tol and -0.005 <= dz <= max_height), i, float(d[i])


def chamber_centres_world(tray_pos: np.ndarray, tray_quat_wxyz: np.ndarray, centres_body: np.ndarray) -> np.ndarray:
    """Tray chamber centres (n, 3) from the tray's body frame to the world."""
    w, x, y, z = np.asarray(tray_quat_wxyz, dtype=float) / np.linalg.norm(tray_quat_wxyz)
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    return np.asarray(centres_body, dtype=float) @ R.T + np.asarray(tray_pos, dtype=float)
