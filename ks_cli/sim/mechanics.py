"""Object mechanics: damage (egg, grape). The squeezable ketchup bottle and its pour are in
`ks_cli.sim.bottle`; the receptacles' geometry (chambers, rims) in `ks_cli.world.receptacles`.

Damage
------
`BreakageMonitor` watches the contact forces on an object's geoms (its body and child bodies)
every step: the contact forces between the object and each other geom are summed (one finger pad
pressing with several contact points is one force; `ks_cli.sim.contact_sensors`), the largest
magnitude is the step's *pair force*, a moving average over ``window_steps`` steps rejects single-step solver spikes,
and the object is broken (egg) or crushed (grape) once that force exceeds ``force_limit`` (N,
from the object's `ObjectSpec`). ``peak_force`` records the largest filtered force seen.
"""

from __future__ import annotations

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


def subtree_bodies(model: Any, body: int | str) -> list[int]:
    """Ids of a body and all its descendants."""
    root = body_id(model, body)
    inside = []
    for b in range(model.nbody):
        node = b
        while node > 0 and node != root:
            node = int(model.body_parentid[node])
        if node == root:
            inside.append(b)
    return inside


def subtree_geoms(model: Any, body: int | str) -> np.ndarray:
    """Geom ids of a body and all its descendants, shape (n,)."""
    inside = np.zeros(model.nbody, dtype=bool)
    inside[subtree_bodies(model, body)] = True
    return np.flatnonzero(inside[np.asarray(model.geom_bodyid)])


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
        self.force_limit = None if force_limit is None else float(force_limit)
        self.window_steps = int(window_steps)
        self.reset()

    def reset(self) -> None:
        self._hist = [0.0] * self.window_steps
        self._n = 0
        self.force = 0.0
        self.raw_force = 0.0
        self.peak_force = 0.0
        self.broken = False
        self.broken_time = float("nan")

    def update(self, raw_force: float, time: float) -> float:
        """Process the current step's pair force (N, `ks_cli.sim.contact_sensors.ContactSensors.pair_force`)
        at simulation time ``time`` (s); returns the filtered pair force (N)."""
        self.raw_force = float(raw_force)
        self._hist[self._n % self.window_steps] = self.raw_force
        self._n += 1
        k = min(self._n, self.window_steps)
        total = self._hist[0]
        for x in self._hist[1:k]:   # in order, as np.mean adds a short window (pairwise only past 8 terms)
            total += x
        self.force = total / k
        self.peak_force = max(self.peak_force, self.force)
        if not self.broken and self.force_limit is not None and self.force > self.force_limit:
            self.broken = True
            self.broken_time = float(time)
        return self.force
