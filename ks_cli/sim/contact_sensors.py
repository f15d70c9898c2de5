"""Contact forces from MuJoCo's own contact sensors: the fingertip pads' and the object's.

MuJoCo's ``contact`` sensor (`<sensor><contact .../>`) matches contacts by geom or body and
reduces them in the engine; with ``reduce="netforce"`` it reports one synthetic contact: the net
force in the world frame, exerted by the first matched element on the second, at the
force-weighted centroid of the matched contacts. Two blocks of sensors are added to a world
(`add_contact_sensors`, before its final compile):

* one per fingertip pad (``geom1`` = the pad; ``found force pos``): the force the pad exerts on
  whatever it touches (N, world), its application point (m) and the number of contacts. This is
  what the 3-axis fingertip sensors measure (`ks_cli.sim.tactile`);
* one per geom that is not part of the object (``body1`` = the object's bodies, ``geom2`` = that
  geom; ``found force``): the total contact force between the object and that geom. The largest
  of their magnitudes is the object's *pair force* that the breakage monitor filters (one finger
  pad pressing with several contact points is one force).

`ContactSensors` reads both blocks from ``data.sensordata`` after a step: a few numpy slices in
place of a Python pass over the contacts. (The per-contact computation from ``efc_force`` is the
reference in ``tests/test_sim_contacts.py``.)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

#: Name prefixes of the sensors this module adds.
PAD_PREFIX, PAIR_PREFIX = "ks_pad_", "ks_pair_"
_FOUND, _FORCE, _POS, _NETFORCE = 1, 2, 16, 3   # MuJoCo's contact-sensor data bits and the netforce reduction


def add_contact_sensors(spec: Any, model: Any, pad_geoms: list[str], object_body: str | None) -> None:
    """Add the pad and object sensors (module docstring) to ``spec``; ``model`` is its compiled form
    (for the geom and body names). ``object_body``: the free object's body name, or None."""
    import mujoco

    for k, name in enumerate(pad_geoms):
        spec.add_sensor(name=f"{PAD_PREFIX}{k}", type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=mujoco.mjtObj.mjOBJ_GEOM,
                        objname=name, intprm=[_FOUND | _FORCE | _POS, _NETFORCE, 1])
    if object_body is None:
        return
    from ks_cli.sim.mechanics import subtree_bodies

    inside = set(subtree_bodies(model, object_body))
    for g in range(model.ngeom):
        if int(model.geom_bodyid[g]) in inside:
            continue
        # subtree1: every geom of the object's bodies, against this one geom
        spec.add_sensor(name=f"{PAIR_PREFIX}{model.geom(g).name}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_XBODY, objname=object_body, reftype=mujoco.mjtObj.mjOBJ_GEOM,
                        refname=model.geom(g).name, intprm=[_FOUND | _FORCE, _NETFORCE, 1])


class ContactSensors:
    """The pads' and the object's contact sensors of a compiled model (module docstring).

    Attributes
    ----------
    n_pads : number of pad sensors (5).
    pair_geoms : (K,) the other geom of each object pair sensor.
    """

    def __init__(self, model: Any, n_pads: int) -> None:
        import mujoco

        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, i) or "" for i in range(model.nsensor)]
        adr, dim = np.asarray(model.sensor_adr), np.asarray(model.sensor_dim)
        pads = [names.index(f"{PAD_PREFIX}{k}") for k in range(n_pads)]
        if any(dim[i] != 7 for i in pads) or np.any(np.diff(adr[pads]) != 7):
            raise ValueError("the pad contact sensors must be consecutive 7-number blocks (found, force, pos)")
        self.n_pads = n_pads
        self._pad = slice(int(adr[pads[0]]), int(adr[pads[0]]) + 7 * n_pads) if pads else slice(0, 0)
        pairs = [i for i, n in enumerate(names) if n.startswith(PAIR_PREFIX)]
        if pairs and (np.any(dim[pairs] != 4) or np.any(np.diff(adr[pairs]) != 4)):
            raise ValueError("the object's pair sensors must be consecutive 4-number blocks (found, force)")
        self._pair = slice(int(adr[pairs[0]]), int(adr[pairs[0]]) + 4 * len(pairs)) if pairs else slice(0, 0)
        self.pair_geoms = np.array([int(model.sensor_refid[i]) for i in pairs], dtype=int)
        self._data: Any = None
        self._views: tuple = ()

    def pads(self, data: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(force (P, 3) each pad exerts, world, N; its application point (P, 3), m; contacts (P,)).
        A pad that presses on nothing (no contact, or contacts without force) has force 0 and point
        0: the force-weighted centroid is not defined. The force and the point are views of
        ``data.sensordata``, valid until the next step (copy them to keep them)."""
        if data is not self._data:   # views of its buffer, made once per data (MuJoCo writes it in place)
            b = data.sensordata[self._pad].reshape(self.n_pads, 7)
            self._data, self._views = data, (b[:, 1:4], b[:, 4:7], b[:, 0], data.sensordata[self._pair])
        force, point, found = self._views[:3]
        return force, point, found.astype(int)

    def pair_force(self, data: Any) -> float:
        """The object's largest total contact force with one other geom (N)."""
        if data is not self._data:
            self.pads(data)
        return _largest_force(self._views[3])


@njit(cache=True)
def _largest_force(block: np.ndarray) -> float:
    """The largest magnitude of the forces in consecutive ``(found, fx, fy, fz)`` records (N)."""
    best = 0.0
    for k in range(block.shape[0] // 4):
        fx, fy, fz = block[4 * k + 1], block[4 * k + 2], block[4 * k + 3]
        best = max(best, fx * fx + fy * fy + fz * fz)
    return float(np.sqrt(best))
