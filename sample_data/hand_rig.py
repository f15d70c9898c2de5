"""A kinematic MuJoCo rig of the simulated hand and one object, for the demonstration generator.

The hand of ``ks_cli/data/hand.toml`` is built alone (`ks_cli.sim.robot_handles.build_robot` with
``arm=False``, palm frame = world frame) with one object on a free joint (so that MuJoCo's
parent filter lets it touch the proximal phalanges). Nothing is simulated forward in time: the
rig sets joint angles directly (`RobotHandles.set_hand_theta`, which also sets the coupled distal
joints), runs ``mj_forward`` and reads MuJoCo's contacts. `HandRig.touch_angle` closes one joint
until a geom of its finger touches the object, the way a teleoperator closes a finger until it
feels the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.sim.mjcf import MjcfFragment
from ks_cli.sim.robot_handles import build_robot


@dataclass(frozen=True)
class ObjectShape:
    """A demonstration object: MuJoCo geom type, MuJoCo size, full extents (m), descriptor shape."""

    geom: str            # "box" | "sphere" | "cylinder" | "ellipsoid"
    size: tuple[float, ...]
    extents: tuple[float, float, float]   # full extents along the object's own x, y, z
    shape: str           # the descriptor written with the demonstration (cube, sphere, ...)


def _object_fragment(obj: ObjectShape) -> MjcfFragment:
    size = " ".join(f"{v:.6g}" for v in obj.size)
    body = (f'<body name="demo_object" pos="0 0 0.3"><freejoint name="demo_object_free"/>'
            f'<geom name="demo_object_geom" type="{obj.geom}" size="{size}" mass="0.05" contype="1" conaffinity="1"/>'
            f'</body>')
    return MjcfFragment(worldbody=body)


class HandRig:
    """The hand (palm fixed at the origin) and one object whose pose the caller sets."""

    def __init__(self, hand: HandConfig, obj: ObjectShape) -> None:
        import mujoco

        self._mj = mujoco
        self.hand = hand
        self.model, self.data, self.handles = build_robot(hand, [_object_fragment(obj)], arm=False,
                                                          base_pos=(0.0, 0.0, 0.0))
        m = self.model
        self.obj_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "demo_object_geom")
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "demo_object_free")
        self.obj_qpos = int(m.jnt_qposadr[jid])
        # geoms moved by each driving joint: the subtree of the joint's body
        self.finger_geoms: list[np.ndarray] = []
        for j in range(len(hand.joints)):
            root = int(m.jnt_bodyid[m.jnt_qposadr.tolist().index(int(self.handles.hand_qpos[j]))])
            bodies = [b for b in range(m.nbody) if self._under(b, root)]
            self.finger_geoms.append(np.flatnonzero(np.isin(m.geom_bodyid, bodies)))

    def _under(self, b: int, root: int) -> bool:
        while b > 0:
            if b == root:
                return True
            b = int(self.model.body_parentid[b])
        return False

    def place(self, pos: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """Object pose in the palm frame."""
        self.data.qpos[self.obj_qpos:self.obj_qpos + 3] = pos
        self.data.qpos[self.obj_qpos + 3:self.obj_qpos + 7] = quat_wxyz

    def touching(self, theta: np.ndarray) -> np.ndarray:
        """(J,) bool: does the finger moved by joint j penetrate the object at ``theta``?
        Also returns contact of the palm as an extra last entry."""
        self.handles.set_hand_theta(self.data, theta)
        self._mj.mj_forward(self.model, self.data)
        out = np.zeros(len(self.finger_geoms) + 1, dtype=bool)
        for c in self.data.contact[: self.data.ncon]:
            if c.dist >= 0.0:
                continue
            g1, g2 = int(c.geom1), int(c.geom2)
            if self.obj_geom not in (g1, g2):
                continue
            other = g2 if g1 == self.obj_geom else g1
            hit = [other in fg for fg in self.finger_geoms]
            out[:-1] |= np.array(hit)
            if not any(hit):
                out[-1] = True
        return out

    def touch_angle(self, theta: np.ndarray, j: int, stop: float, step: float = 0.01) -> float | None:
        """Close joint ``j`` from ``theta[j]`` towards ``stop`` until its finger first touches the
        object (bisected to 1 mrad); ``None`` if it reaches ``stop`` without touching."""
        th = np.array(theta, dtype=float)
        a0 = float(th[j])
        if self.touching(th)[j]:
            return a0
        n = max(1, int(np.ceil(abs(stop - a0) / step)))
        prev = a0
        for a in np.linspace(a0, stop, n + 1)[1:]:
            th[j] = a
            if self.touching(th)[j]:
                lo, hi = prev, float(a)
                while abs(hi - lo) > 1e-3:
                    mid = 0.5 * (lo + hi)
                    th[j] = mid
                    if self.touching(th)[j]:
                        hi = mid
                    else:
                        lo = mid
                return lo
            prev = float(a)
        return None
