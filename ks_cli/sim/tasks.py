"""The three tasks of the paper's Section IV as scenes, grasp frames, phases and success tests.

* ``egg``: pick the egg (lying on the table), carry it over the egg tray, turn it about the
  vertical so that its long axis lies along a chamber's diagonal (the only way a 57 mm egg fits
  a 52 mm chamber lying down: "inserted with minor clockwise orientation such that the axis of
  the egg gets aligned with the chamber"), with the small synergy change of the manipulation
  via-point, and release it into the chamber. Success: the egg rests within ``place_tolerance``
  (horizontal) of a chamber centre with its lowest point below the tray's rim (a lying 57 mm egg
  sinks into a 52 mm chamber and rests on its walls, as in a real tray), never broken, never
  dropped on the way.
* ``ketchup``: grasp the standing bottle in the middle (side grasp), carry it over the plate,
  invert it (180 degrees), squeeze index and middle against the thumb to pour, turn it back and
  put it down. Success: the poured amount lands within ``[target_min, target_max]`` (g), the
  bottle is never dropped.
* ``grape``: pick the grape, carry it over the bowl, release it. Success: the grape rests inside
  the bowl's rim circle and was never crushed. (Needs a 4-synergy model: docs/tasks.md.)

Phases (in order; `PHASES`): ``perceive``, ``approach``, ``descend``, ``grasp``, ``lift``,
``carry``, ``manipulate``, ``place``, ``release``, ``retreat``, ``done``.

Frames: the world frame is the robot base frame (`ks_cli.sim.world`). The *grasp frame* is built
from two unit vectors: the opposition axis (thumb pad -> mean of the opposing pads, from the
hand kinematics at the grasp posture) and the palm normal. For a top grasp (egg, grape) the palm
normal points down and the opposition axis is horizontal across the object's short axis; for the
side grasp (ketchup) the palm faces sideways, the opposition axis points radially (away from the
robot) and the bottle's axis is vertical between thumb and fingers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ks_cli.sim.objects import CATALOGUE, ObjectSpec, tray_chamber_centres
from ks_cli.sim.task_config import TaskConfig
from ks_cli.sim.world import TABLE_HEIGHT, Placement
from ks_cli.transforms import yaw_quat_wxyz

PHASES = ("perceive", "approach", "descend", "grasp", "lift", "carry", "manipulate", "place", "release",
          "retreat", "done")

#: Grasp style per task: "top" (palm down) or "side" (palm facing sideways).
GRASP_STYLE = {"egg": "top", "grape": "top", "ketchup": "side"}



def object_spec(cfg: TaskConfig, mass: float | None = None, friction: float | None = None) -> ObjectSpec:
    """The catalogue spec of the task's object with the config's (or given) mass, friction, limit."""
    base = CATALOGUE[cfg.object.kind]
    return replace(base, mass=cfg.object.mass if mass is None else mass,
                   friction=cfg.object.friction if friction is None else friction,
                   force_limit=cfg.object.force_limit)


@dataclass(frozen=True)
class SceneLayout:
    """Where things are at the start of an episode (ground truth, world frame)."""

    object_pos: np.ndarray       # (3,) body origin
    object_yaw: float            # rad
    target_pos: np.ndarray       # (3,)
    target_yaw: float
    mass: float
    friction: float
    disturbance: np.ndarray | None = None   # (3,) N, the push on the held object
    disturbance_delay: float = 0.0          # s after the lift starts


def nominal_layout(cfg: TaskConfig) -> SceneLayout:
    """The layout of the config without randomisation."""
    spec = CATALOGUE[cfg.object.kind]
    tspec = CATALOGUE[cfg.target.kind]
    ox, oy = cfg.object.position
    tx, ty = cfg.target.position
    return SceneLayout(object_pos=np.array([ox, oy, TABLE_HEIGHT + spec.half_height]),
                       object_yaw=np.deg2rad(cfg.object.yaw_deg),
                       target_pos=np.array([tx, ty, TABLE_HEIGHT + tspec.half_height]),
                       target_yaw=np.deg2rad(cfg.target.yaw_deg), mass=cfg.object.mass,
                       friction=cfg.object.friction)


def random_layout(cfg: TaskConfig, rng: np.random.Generator) -> SceneLayout:
    """A randomised layout: object pose +-``position`` m / +-``yaw_deg``, mass and friction +-."""
    r = cfg.randomize
    base = nominal_layout(cfg)
    dxy = rng.uniform(-r.position, r.position, size=2)
    dyaw = np.deg2rad(rng.uniform(-r.yaw_deg, r.yaw_deg))
    tdxy = rng.uniform(-r.position, r.position, size=2) * 0.5
    push = None
    if r.disturbance > 0:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        push = d * r.disturbance * rng.uniform(0.5, 1.0)
    delay = float(rng.uniform(0.3, 2.0))
    return replace(base,
                   disturbance=push, disturbance_delay=delay,
                   object_pos=base.object_pos + np.array([dxy[0], dxy[1], 0.0]),
                   object_yaw=base.object_yaw + dyaw,
                   target_pos=base.target_pos + np.array([tdxy[0], tdxy[1], 0.0]),
                   mass=cfg.object.mass * (1.0 + rng.uniform(-r.mass, r.mass)),
                   friction=cfg.object.friction * (1.0 + rng.uniform(-r.friction, r.friction)))


#: Rolling friction (m) of the round task objects. MuJoCo's ellipsoid egg and grape are perfectly
#: symmetric and roll away at the slightest numerical asymmetry of the contact; a real egg's
#: centre of mass sits off its geometric centre and a grape is not round, so both rest where
#: they are put. 2 mm of rolling friction reproduces that.
ROLLING_FRICTION = 0.002


def _round_object_xml(name: str, spec: ObjectSpec, pos: np.ndarray, quat: np.ndarray) -> str:
    from ks_cli.sim.objects import object_body_xml

    xml = object_body_xml(name, spec, pos, quat, free=True)
    # rolling friction needs condim 6 (MuJoCo takes the larger condim of a contact's two geoms)
    return xml.replace(' 0.005 0.0001"', f' 0.005 {ROLLING_FRICTION:g}"').replace('condim="4"', 'condim="6"')


def scene_placements(cfg: TaskConfig, layout: SceneLayout, object_body_xml: str | None = None) -> list[Placement]:
    """Placements of the task's object (free) and receptacle (fixed to the table)."""
    spec = object_spec(cfg, layout.mass, layout.friction)
    if object_body_xml is None and spec.shape in ("ellipsoid", "sphere"):
        object_body_xml = _round_object_xml(cfg.object.kind, spec, layout.object_pos, yaw_quat_wxyz(layout.object_yaw))
    return [
        Placement(cfg.object.kind, spec, layout.object_pos, yaw_quat_wxyz(layout.object_yaw), free=True,
                  body_xml=object_body_xml),
        Placement(cfg.target.kind, CATALOGUE[cfg.target.kind], layout.target_pos, yaw_quat_wxyz(layout.target_yaw),
                  free=False),
    ]


def grasp_rotation(u_palm: np.ndarray, n_palm: np.ndarray, u_world: np.ndarray, n_world: np.ndarray) -> np.ndarray:
    """Palm orientation R (palm -> world) that maps the palm-frame opposition axis ``u_palm`` onto
    ``u_world`` and the palm normal ``n_palm`` (orthogonalised against ``u_palm``) onto ``n_world``."""
    u_p = u_palm / np.linalg.norm(u_palm)
    n_p = n_palm - np.dot(n_palm, u_p) * u_p
    n_p /= np.linalg.norm(n_p)
    u_w = u_world / np.linalg.norm(u_world)
    n_w = n_world - np.dot(n_world, u_w) * u_w
    n_w /= np.linalg.norm(n_w)
    P = np.column_stack([u_p, n_p, np.cross(u_p, n_p)])
    W = np.column_stack([u_w, n_w, np.cross(u_w, n_w)])
    return W @ P.T


def grasp_axes(style: str, object_pos: np.ndarray, long_axis_world: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """World opposition axis and palm normal of the grasp.

    ``top``: palm normal down; opposition axis horizontal, across the object's horizontal long
    axis if it has one (else radial). ``side``: palm normal horizontal (tangential, to the
    robot's left of the object), opposition axis radial (from the robot towards the object).
    """
    radial = np.array([object_pos[0], object_pos[1], 0.0])
    radial /= max(np.linalg.norm(radial), 1e-9)
    if style == "side":
        return radial, np.cross(np.array([0.0, 0.0, 1.0]), radial) * -1.0
    u = radial
    if long_axis_world is not None:
        la = np.array([long_axis_world[0], long_axis_world[1], 0.0])
        if np.linalg.norm(la) > 0.5:   # a clearly horizontal long axis: grasp across it
            la /= np.linalg.norm(la)
            u = np.cross(np.array([0.0, 0.0, 1.0]), la)
            if np.dot(u, radial) < 0:
                u = -u
    return u, np.array([0.0, 0.0, -1.0])


def chamber_centres_world(target_pos: np.ndarray, target_yaw: float, spec: ObjectSpec) -> np.ndarray:
    """World positions (n, 3) of a tray's chamber floors (centre of each chamber's base)."""
    c = tray_chamber_centres(spec)
    cy, sy = np.cos(target_yaw), np.sin(target_yaw)
    R = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return c @ R.T + target_pos


def tray_rim_height(target_pos: np.ndarray, spec: ObjectSpec) -> float:
    """World height of a tray's (or bowl's, plate's) top edge."""
    return float(target_pos[2] + spec.half_extents[2])


def egg_success(egg_pos: np.ndarray, egg_bottom: float, chambers: np.ndarray, rim_z: float,
                tol: float) -> tuple[bool, float, int]:
    """Whether the egg rests in a chamber: its centre within ``tol`` (horizontally) of a chamber
    centre and its lowest point below the tray's rim (sunk into the chamber, resting on its floor
    or walls). Returns (success, horizontal distance (m), chamber index)."""
    dxy = np.linalg.norm(chambers[:, :2] - egg_pos[:2], axis=1)
    i = int(np.argmin(dxy))
    return bool(dxy[i] <= tol and egg_bottom < rim_z), float(dxy[i]), i


def in_bowl(obj_pos: np.ndarray, bowl_pos: np.ndarray, spec: ObjectSpec) -> tuple[bool, float]:
    """(inside the bowl's rim circle and below its rim, horizontal distance to the bowl's axis)."""
    r = float(np.linalg.norm(obj_pos[:2] - bowl_pos[:2]))
    rim = spec.size[0]
    top = bowl_pos[2] + spec.half_extents[2]
    return bool(r < rim * 0.85 and obj_pos[2] < top), r


class KetchupMechanism:
    """The squeezable bottle of the ketchup task and its pour model (`ks_cli.sim.mechanics`).

    ``body_xml`` replaces the plain cylinder with the compliant-wall bottle; `bind` attaches the
    `PourModel` to the compiled model; `step` advances the flow once per control step.
    ``squeeze_force_target`` is the grip force the tactile regulator holds while pouring.
    """

    fragment = None

    def __init__(self, cfg: TaskConfig, layout: SceneLayout) -> None:
        from ks_cli.sim.mechanics import ketchup_body_xml

        spec = object_spec(cfg, layout.mass, layout.friction)
        self.body_xml = ketchup_body_xml(spec, cfg.object.kind, layout.object_pos, yaw_quat_wxyz(layout.object_yaw))
        self.name = cfg.object.kind
        self.squeeze_force_target = float(cfg.grasp.force_max)
        self.pour = None

    def bind(self, model) -> None:
        from ks_cli.sim.mechanics import PourModel

        self.pour = PourModel(model, self.name)

    def step(self, model, data, dt: float) -> None:
        self.pour.update(model, data, dt)

    def poured(self) -> float:
        """Ketchup poured so far (g)."""
        return float(self.pour.poured_g) if self.pour is not None else 0.0
