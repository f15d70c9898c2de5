"""What the force efficiency's least grip assumes (docs/tasks.md, "What the force efficiency measures
here"): the monitor treats the pads as point contacts with Coulomb friction, while MuJoCo's contacts
with the round objects (``condim 6``) also carry torsional and rolling moments. On a wet egg that the
band holds, the monitor's least grip exceeds the grip that held it, and the least grip under the
simulated contact model (this file's linear program, the reference of the docs' diagnostic) lies
below it. (slow: an egg episode)"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from ks_cli.config import load_hand
from ks_cli.control.grasp import GRAVITY
from ks_cli.control.synergy import reference_from_model
from ks_cli.sim import monitors
from ks_cli.studies.cells import CellKey
from ks_cli.studies.spec import EpisodeSettings
from ks_cli.studies.units import Unit, unit_episode
from ks_cli.tasks.rollout import run_episode
from ks_cli.tasks.task_config import load_task_config

SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=5)))


def soft_finger_least_grip(points: np.ndarray, frames: np.ndarray, friction: np.ndarray, com: np.ndarray,
                           wrench: np.ndarray, thumb: np.ndarray) -> float:
    """The least grip ``max(thumb's normal force, the others' sum)`` with which contacts at ``points``
    (world), MuJoCo contact frames ``frames`` (k, 3, 3: rows normal, t1, t2; the normal into the
    object) and ``friction`` (k, 5: sliding t1, t2, torsional, rolling t1, t2) hold ``wrench`` on the
    object (force and moment about ``com``): per contact a force and a moment inside the polytope
    ``sum_j |x_j| / mu_j <= f_n`` inscribed in MuJoCo's elliptic cone (so a little more than the
    cone needs). ``thumb`` marks the thumb pad's contacts. Infinite when no forces can hold it."""
    k = len(points)
    nv = 6 * k + 1
    A_eq = np.zeros((6, nv))
    A_ub, b_ub = [], []
    for i in range(k):
        B = frames[i].T   # local (n, t1, t2) -> world
        r = points[i] - com
        for j in range(3):
            A_eq[:3, 6 * i + j] = B[:, j]
            A_eq[3:, 6 * i + j] = np.cross(r, B[:, j])
            A_eq[3:, 6 * i + 3 + j] = B[:, j]   # moments: torsion about n, rolling about t1, t2
        mu = friction[i]
        for sg in SIGNS:
            row = np.zeros(nv)
            row[6 * i] = -1.0
            row[6 * i + 1:6 * i + 6] = sg / mu
            A_ub.append(row)
            b_ub.append(0.0)
    for side in (thumb, ~thumb):
        row = np.zeros(nv)
        row[6 * np.flatnonzero(side)] = 1.0
        row[-1] = -1.0
        A_ub.append(row)
        b_ub.append(0.0)
    c = np.zeros(nv)
    c[-1] = 1.0
    res = linprog(c, A_ub=np.array(A_ub), b_ub=np.array(b_ub), A_eq=A_eq, b_eq=wrench,
                  bounds=[(None, None)] * nv, method="highs")
    return float(res.x[-1]) if res.status == 0 else float("inf")


def _episode_least_grips(monkeypatch, ref, condition: str, level: float | None, seed: int):
    """One egg episode (touch, band; oracle perception, analytic motors) and, at every least-grip
    check of the monitor, (the monitor's least grip, the soft-finger least grip of the static weight)."""

    cfg = load_task_config("egg")
    key = CellKey("egg", condition, level, "touch", "calibration", force_min=cfg.grasp.force_min,
                  force_max=cfg.grasp.force_max, force_limit=cfg.object.force_limit)
    cfg, hand, opts = unit_episode(Unit(key, 0, seed), cfg, load_hand(), EpisodeSettings(perception=False, motor_network=False))
    seen: list[tuple[float, float]] = []
    original = monitors.Monitors._least_grip

    def recording(self, normals, points):
        value = original(self, normals, points)
        env = self.env
        m, d = env.model, env.data
        pads = np.arange(m.ngeom)[env.h.rows.pad_geoms]
        thumb_geom = int(pads[0])
        rows = []
        for i in range(d.ncon):
            con = d.contact[i]
            other = con.geom2 if con.geom1 == env.obj_geom else con.geom1 if con.geom2 == env.obj_geom else -1
            if other in pads:
                frame = con.frame.reshape(3, 3).copy()
                if con.geom1 == env.obj_geom:   # MuJoCo's normal points from geom1 to geom2: into the object
                    frame = -frame
                rows.append((con.pos.copy(), frame, con.friction.copy(), other == thumb_geom))
        if len(rows) >= 2:
            w = np.zeros(6)
            w[:3] = -env.scene.object_spec.mass * GRAVITY
            pts, frames, fr, th = (np.array(x) for x in zip(*rows))
            seen.append((value, soft_finger_least_grip(pts, frames, fr, d.xipos[env.obj_body], w, th.astype(bool))))
        return value

    monkeypatch.setattr(monitors.Monitors, "_least_grip", recording)
    result = run_episode(cfg, hand, ref, None, opts)
    return result, np.array(seen)


@pytest.fixture(scope="module")
def egg_reference(model_path):
    from ks_cli.io.synergy_model import load_synergy_model

    return reference_from_model(load_synergy_model(model_path), "egg")


@pytest.mark.slow
def test_the_monitors_point_contact_least_grip_overstates_what_holds_a_wet_egg(monkeypatch, egg_reference):
    """Seed 1005 (calibration): the band holds the wet egg at 3.14 N mean grip; the monitor's least grip
    peaks at 3.53 N (efficiency 0.89), the soft-finger least grip at 2.84 N."""
    result, seen = _episode_least_grips(monkeypatch, egg_reference, "slippery", 0.2, 1005)
    assert result.success, result.reason
    grip = result.metrics["grip_force_mean"]
    monitor, soft_finger = seen[:, 0].max(), seen[:, 1].max()
    assert len(seen) >= 200   # the least-grip checks of the hold (every 10 control steps)
    assert result.metrics["force_efficiency"] < 0.95 and monitor > 1.05 * grip   # point contacts need more than held it
    assert soft_finger < 0.95 * grip and soft_finger < 0.85 * monitor           # the simulated contacts need less
