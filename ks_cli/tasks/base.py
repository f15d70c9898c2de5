"""What every task shares: the randomised scene, the phase sequence, the outcome.

A task module defines a `Task` subclass with four parts (the paper's Section IV tasks):

* ``layout``: `scene(cfg, rng)` -> the ground-truth `SceneSpec` (object, receptacle, mechanism);
* ``plan``: `plan(agent, per)` -> where the object goes (placement, via-points of the hand);
* ``manipulate``: `manipulate(agent, p, R, carry_obj)` -> the task's manipulation phase;
* ``success``: `success(env, agent)` -> (ok, failure kind, reason) from the ground truth.

`Task.run` is the common sequence: perceive -> plan -> approach -> descend -> grasp -> lift ->
carry -> manipulate -> place -> release -> retreat -> done.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ks_cli.sim.env import SceneSpec
from ks_cli.sim.task_config import TaskConfig
from ks_cli.sim.world import TABLE_HEIGHT
from ks_cli.world.catalogue import CATALOGUE, ObjectSpec, sample_force_limit

#: Rolling friction (m) of the round task objects. MuJoCo's ellipsoid egg and grape are perfectly
#: symmetric and roll away at the slightest numerical asymmetry of the contact; a real egg's
#: centre of mass sits off its geometric centre and a grape is not round, so both rest where
#: they are put. 2 mm of rolling friction reproduces that.
ROLLING_FRICTION = 0.002


@dataclass(frozen=True)
class Variation:
    """The randomised properties of one episode (what a real tabletop varies)."""

    dxy: tuple[float, float] = (0.0, 0.0)
    dyaw: float = 0.0
    target_dxy: tuple[float, float] = (0.0, 0.0)
    mass_scale: float = 1.0
    friction_scale: float = 1.0
    size_scale: float = 1.0
    force_limit: float | None = None
    noise_scale: float = 1.0
    stiffness_scale: float = 1.0
    disturbance: np.ndarray | None = None
    disturbance_delay: float = 0.0


def sample_variation(cfg: TaskConfig, rng: np.random.Generator, *, disturb: bool = False) -> Variation:
    """Draw one `Variation` from the config's ``[randomize]`` ranges (the push only with ``disturb``)."""
    r = cfg.randomize
    dxy = rng.uniform(-r.position, r.position, size=2)
    dyaw = float(np.deg2rad(rng.uniform(-r.yaw_deg, r.yaw_deg)))
    tdxy = rng.uniform(-r.position, r.position, size=2) * 0.5
    push = None
    d = rng.normal(size=3)
    mag = rng.uniform(0.5, 1.0)
    if disturb and r.disturbance > 0:
        push = d / np.linalg.norm(d) * r.disturbance * mag
    delay = float(rng.uniform(0.3, 2.0))
    mass = 1.0 + rng.uniform(-r.mass, r.mass)
    fric = 1.0 + rng.uniform(-r.friction, r.friction)
    noise = 1.0 + rng.uniform(0.0, r.noise_scale)
    size = 1.0 + rng.uniform(-r.size, r.size)
    lo, hi = r.force_limit
    if hi > 0:                                     # the config's own range
        limit = float(rng.uniform(lo, hi))
    else:                                          # the catalogue's literature range (docs/simulation.md)
        limit = sample_force_limit(CATALOGUE[cfg.object.kind], rng)
    # drawn last, and only when randomised, so that the other draws of a seed stay what they were
    stiff = 1.0 + float(rng.uniform(-r.stiffness, r.stiffness)) if r.stiffness > 0 else 1.0
    return Variation(dxy=(float(dxy[0]), float(dxy[1])), dyaw=dyaw, target_dxy=(float(tdxy[0]), float(tdxy[1])), mass_scale=mass, friction_scale=fric, size_scale=size,
                     force_limit=limit, noise_scale=noise, stiffness_scale=stiff, disturbance=push,
                     disturbance_delay=delay)


def scaled_spec(spec: ObjectSpec, scale: float) -> ObjectSpec:
    """The spec with every length scaled (a smaller or larger egg of the same shape)."""
    if scale == 1.0:
        return spec
    if spec.shape in ("ellipsoid", "sphere", "cylinder", "box"):
        return replace(spec, size=tuple(float(s) * scale for s in spec.size))
    return spec


class Task(ABC):
    """Base class of the task modules (module docstring)."""

    name = ""
    style = "top"            # grasp style: "top" (palm down) or "side" (palm facing sideways)
    reperceive = False       # look again at the held object before placing
    fragile = True           # the object breaks above its (true) force limit; False: it cannot be damaged

    def object_spec(self, cfg: TaskConfig, v: Variation) -> ObjectSpec:
        base = CATALOGUE[cfg.object.kind]
        limit = (cfg.object.force_limit if v.force_limit is None else v.force_limit) if self.fragile else None
        spec = replace(base, mass=cfg.object.mass * v.mass_scale, friction=cfg.object.friction * v.friction_scale,
                       force_limit=limit)
        return scaled_spec(spec, v.size_scale)

    def object_body_xml(self, cfg: TaskConfig, spec: ObjectSpec, pos: np.ndarray, yaw: float) -> str | None:
        from ks_cli.sim.objects import object_body_xml
        from ks_cli.transforms import yaw_quat_wxyz

        if spec.shape not in ("ellipsoid", "sphere"):
            return None
        xml = object_body_xml(cfg.object.kind, spec, pos, yaw_quat_wxyz(yaw), free=True)
        # rolling friction needs condim 6 (MuJoCo takes the larger condim of a contact's two geoms)
        return xml.replace(' 0.005 0.0001"', f' 0.005 {ROLLING_FRICTION:g}"').replace('condim="4"', 'condim="6"')

    def mechanism(self, cfg: TaskConfig, spec: ObjectSpec, pos: np.ndarray, yaw: float) -> tuple[Any, str | None]:
        """(mechanism, object body XML): none for a plain object."""
        return None, self.object_body_xml(cfg, spec, pos, yaw)

    def scene(self, cfg: TaskConfig, v: Variation) -> SceneSpec:
        spec = self.object_spec(cfg, v)
        tspec = CATALOGUE[cfg.target.kind]
        ox, oy = cfg.object.position
        tx, ty = cfg.target.position
        pos = np.array([ox + v.dxy[0], oy + v.dxy[1], TABLE_HEIGHT + spec.half_height])
        yaw = float(np.deg2rad(cfg.object.yaw_deg) + v.dyaw)
        mech, body = self.mechanism(cfg, spec, pos, yaw)
        r = cfg.randomize
        return SceneSpec(object_name=cfg.object.kind, object_spec=spec, object_pos=pos, object_yaw=yaw,
                         target_name=cfg.target.kind, target_spec=tspec,
                         target_pos=np.array([tx + v.target_dxy[0], ty + v.target_dxy[1], TABLE_HEIGHT + tspec.half_height]),
                         target_yaw=float(np.deg2rad(cfg.target.yaw_deg)), object_body_xml=body, mechanism=mech,
                         disturbance=v.disturbance, disturbance_delay=v.disturbance_delay,
                         disturbance_duration=r.disturbance_duration, object_stiffness=v.stiffness_scale)

    # ---------------------------------------------------------------- the parts a task defines
    def hand_via_points(self, agent: Any) -> list[tuple[float, np.ndarray]]:
        """Extra (tau, e) via-points of the hand (the manipulation end-point e_m)."""
        from ks_cli.control.mapping import manipulation_via_points

        cfg = agent.cfg
        e_m = manipulation_via_points(agent.mapping, cfg.manipulation.kind, np.asarray(cfg.manipulation.synergy_delta))
        agent.e_manip = e_m
        return [(agent.ref.tau_manip, e_m)]

    def reach_check(self, agent: Any) -> None:  # noqa: B027  (an optional hook, empty by default)
        """Extra reachability test of a grasp candidate (default: none)."""

    def plan(self, agent: Any, per: Any) -> None:
        """Placement from the perceived receptacle: ``agent.place_xy``, ``agent.rim_z``."""
        from ks_cli.sim.tasks import tray_rim_height

        agent.place_xy = np.asarray(per.target_pos, dtype=float)[:2]
        agent.rim_z = tray_rim_height(np.asarray(per.target_pos, dtype=float), CATALOGUE[agent.cfg.target.kind])

    def carry_goal(self, agent: Any) -> tuple[np.ndarray, np.ndarray]:
        """(object centre while carried, extra rotation about the vertical)."""
        return np.array([agent.place_xy[0], agent.place_xy[1], agent.table_z + agent.cfg.motion.carry_height]), np.eye(3)

    def manipulate(self, agent: Any, p: np.ndarray, R: np.ndarray, carry_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # no manipulation ("none"): the hand holds the grasp; a task with a manipulation end-point
        # follows the reference's manipulation segment
        span = None if agent.cfg.manipulation.kind == "none" else (agent.ref.tau_grasp, agent.ref.tau_manip)
        agent.hold_for("manipulate", max(agent.cfg.manipulation.duration, 0.05), held=True, tau_span=span)
        return p, R

    @abstractmethod
    def place_goal(self, agent: Any, carry_obj: np.ndarray) -> np.ndarray:
        """Where the carried object's centre goes down (world frame, m)."""

    @abstractmethod
    def success(self, env: Any, agent: Any) -> tuple[bool, str, str]:
        """(success, failure kind, reason) from the episode's end state (after the episode only)."""

    # ---------------------------------------------------------------- the common sequence
    def run(self, agent: Any, per: Any) -> tuple[bool, str, str]:
        """Plan and execute the task after perception; returns (success, failure kind, reason)."""
        mo, ref = agent.cfg.motion, agent.ref
        agent.per = per
        agent.plan_hand(per, via_fn=self.hand_via_points)
        agent.plan_grasp(per, extra_check=self.reach_check)
        self.plan(agent, per)
        p0, R0, _ = agent.env.palm_fk(agent.q_cmd)
        agent.move("approach", p0, R0, agent.p_pre, agent.R_grasp, tau=(0.0, ref.tau_pre))
        agent.move("descend", agent.p_pre, agent.R_grasp, agent.p_grasp, agent.R_grasp, tau=(ref.tau_pre, ref.tau_pre),
                   speed=mo.speed * 0.5)
        agent.grasp()
        up = np.array([0.0, 0.0, 1.0])
        p_lift = agent.p_grasp + up * mo.lift_height
        agent.move("lift", agent.p_grasp, agent.R_grasp, p_lift, agent.R_grasp, held=True, speed=mo.speed * 0.6)
        carry_obj, Rz = self.carry_goal(agent)
        R_carry = Rz @ agent.R_grasp
        p_carry = carry_obj - R_carry @ agent.obj_in_palm_est
        agent.move("carry", p_lift, agent.R_grasp, p_carry, R_carry, held=True)
        p_m, R_m = self.manipulate(agent, p_carry, R_carry, carry_obj)
        place_obj = self.place_goal(agent, carry_obj)
        if self.reperceive and agent.perception is not None:
            seen = agent.perception.reperceive_held(carry_obj, agent.robot_mask)
            agent.metrics["reperceived"] = seen is not None
            if seen is not None:   # correct the placement for the object's shift in the hand
                agent.metrics["replace_correction"] = float(np.linalg.norm(seen[:2] - carry_obj[:2]))
                p_m2 = p_m + (carry_obj - np.array([seen[0], seen[1], carry_obj[2]]))
                agent.move("manipulate", p_m, R_m, p_m2, R_m, held=True, speed=mo.speed * 0.5)
                p_m = p_m2
        p_place = p_m + (place_obj - carry_obj)
        agent.move("place", p_m, R_m, p_place, R_m, held=True, speed=mo.speed * 0.5)
        agent.release()
        p_ret = p_place + up * mo.approach_height
        if self.style == "side":
            p_ret = p_place - agent.n_w * mo.approach_height + np.array([0.0, 0.0, 0.03])
        agent.move("retreat", p_place, R_m, p_ret, R_m, speed=mo.speed)
        agent.hold_for("done", self.settle_after, held=False)
        return self.success(agent.env, agent)

    settle_after = 0.5
