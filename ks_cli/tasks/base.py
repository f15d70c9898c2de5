"""What a task declares: its scene, its plan and its success test (paper Section IV).

A task module defines a `Task` subclass. It never drives the episode and never touches another
object's state; it declares:

* the **scene** (`Task.scene`): the ground-truth layout of one episode from the task config and
  its `ks_cli.tasks.variation.Variation`;
* the **plan** (`Task.plan`): a generator of typed segments (`ks_cli.tasks.plan`) from what the
  robot perceived and planned (`PlanContext`): approach -> descend -> grasp (close, squeeze) ->
  lift -> carry -> manipulate -> [look] -> place -> release -> retreat -> done. A task changes
  the parts that are its own: the hand's manipulation via-points (`via_points`), the placement
  (`placement`, `place_goal`), the carry pose (`carry_goal`), the manipulation (`manipulate`) and
  a reachability test of a grasp candidate (`reach_check`). The one decision point is the look
  at the held object before placing: the generator receives its centre (or None);
* the **success test** (`Task.success`): the outcome from the episode's ground truth, after the
  episode.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Generator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ks_cli.control.mapping import GraspMapping, manipulation_via_points
from ks_cli.control.synergy import SynergyReference
from ks_cli.sim.env import SceneSpec
from ks_cli.sim.tabletop import TABLE_HEIGHT
from ks_cli.tasks.perceived_scene import PerceivedScene
from ks_cli.tasks.plan import Close as CloseHand
from ks_cli.tasks.plan import Hold, Look, Move, Release, Segment, Squeeze, move_duration
from ks_cli.tasks.planning import GraspPose, HandPlan
from ks_cli.tasks.task_config import TaskConfig
from ks_cli.tasks.variation import Variation, scaled_spec
from ks_cli.world.catalogue import CATALOGUE, ObjectSpec

#: Rolling friction (m) of the round task objects. MuJoCo's ellipsoid egg and grape are perfectly
#: symmetric and roll away at the slightest numerical asymmetry of the contact; a real egg's
#: centre of mass sits off its geometric centre and a grape is not round, so both rest where
#: they are put. 2 mm of rolling friction reproduces that.
ROLLING_FRICTION = 0.002

#: The plan's generator: yields segments, receives the look's result (the held object's centre or None).
PlanGenerator = Generator[Segment, "np.ndarray | None", None]
#: The manipulation's generator: yields segments, returns the palm pose it ends at.
ManipulationGenerator = Generator[Segment, "np.ndarray | None", "tuple[np.ndarray, np.ndarray]"]


@dataclass(frozen=True)
class Placement:
    """Where the object goes, from the perceived receptacle: the horizontal goal (m), the rim's
    height (m) and the receptacle's perceived yaw (rad)."""

    xy: np.ndarray
    rim_z: float
    target_yaw: float = 0.0


@dataclass(frozen=True)
class PlanContext:
    """What a task's plan is made from: the configs, the perceived scene, the hand's and the arm's
    plans, the placement, the palm's home pose, whether the hand regulates by touch and whether a
    camera can look at the held object."""

    cfg: TaskConfig
    ref: SynergyReference
    per: PerceivedScene
    hand: HandPlan
    grasp: GraspPose
    placement: Placement
    home: tuple[np.ndarray, np.ndarray]
    tactile: bool
    can_look: bool


@dataclass(frozen=True)
class Outcome:
    """A task's verdict on an episode: success, the failure kind ('' on success), a one-line
    reason and the task's own metrics (placement error, ketchup poured, ...)."""

    success: bool
    failure: str
    reason: str
    metrics: dict[str, Any] = field(default_factory=dict)


class Task(ABC):
    """Base class of the task modules (module docstring); a task defines `place_goal` and `success`."""

    name = ""
    style = "top"            # grasp style: "top" (palm down) or "side" (palm facing sideways)
    reperceive = False       # look again at the held object before placing
    fragile = True           # the object breaks above its (true) force limit; False: it cannot be damaged
    settle_after = 0.5       # s of the "done" phase after the retreat

    # ---------------------------------------------------------------- the scene
    def object_spec(self, cfg: TaskConfig, v: Variation) -> ObjectSpec:
        base = CATALOGUE[cfg.object.kind]
        limit = (cfg.object.force_limit if v.force_limit is None else v.force_limit) if self.fragile else None
        mass, mu = cfg.object.mass * v.mass_scale, cfg.object.friction * v.friction_scale
        w = v.change   # a study condition's true values (ks_cli.studies.conditions)
        if w is not None:
            mass += w.added_mass
            mu = mu if w.friction is None else w.friction
            limit = limit if w.force_limit is None or not self.fragile else w.force_limit
            if w.torsional_friction is not None:
                base = replace(base, torsional_friction=w.torsional_friction)
        spec = replace(base, mass=mass, friction=mu, force_limit=limit)
        return scaled_spec(spec, v.size_scale)

    def object_body_xml(self, cfg: TaskConfig, spec: ObjectSpec, pos: np.ndarray, yaw: float) -> str | None:
        from ks_cli.sim.objects import object_body_xml
        from ks_cli.transforms import yaw_quat_wxyz

        if spec.shape not in ("ellipsoid", "sphere"):
            return None
        return object_body_xml(cfg.object.kind, spec, pos, yaw_quat_wxyz(yaw), free=True, rolling_friction=ROLLING_FRICTION)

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
        if v.change is not None and v.change.content_g is not None:
            mech.set_content(v.change.content_g)   # a bottle's content (the payload condition)
        r = cfg.randomize
        duration = v.change.push_duration if v.change is not None and v.change.push is not None else \
            r.disturbance_duration
        return SceneSpec(object_name=cfg.object.kind, object_spec=spec, object_pos=pos, object_yaw=yaw,
                         target_name=cfg.target.kind, target_spec=tspec,
                         target_pos=np.array([tx + v.target_dxy[0], ty + v.target_dxy[1], TABLE_HEIGHT + tspec.half_height]),
                         target_yaw=float(np.deg2rad(cfg.target.yaw_deg)), object_body_xml=body, mechanism=mech,
                         disturbance=v.disturbance, disturbance_delay=v.disturbance_delay,
                         disturbance_duration=duration, object_stiffness=v.stiffness_scale,
                         motor_gain=None if v.change is None else v.change.motor_gain,
                         motor_friction=None if v.change is None else v.change.motor_friction)

    # ---------------------------------------------------------------- the parts a task defines
    def via_points(self, mapping: GraspMapping, ref: SynergyReference, cfg: TaskConfig) -> list[tuple[float, np.ndarray]]:
        """Extra (tau, e) via-points of the hand: the manipulation end-point e_m."""
        e_m = manipulation_via_points(mapping, cfg.manipulation.kind, np.asarray(cfg.manipulation.synergy_delta))
        return [(ref.tau_manip, e_m)]

    def reach_check(self, pose: GraspPose, per: PerceivedScene, cfg: TaskConfig,
                    ik: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]) -> None:
        """Extra reachability test of a grasp candidate (raises `EpisodeFailure`; default: none)."""
        return None

    def placement(self, per: PerceivedScene, grasp: GraspPose, cfg: TaskConfig) -> Placement:
        """The placement from the perceived receptacle: its centre, at its rim."""
        from ks_cli.world.receptacles import tray_rim_height

        tpos = np.asarray(per.target_pos, dtype=float)
        return Placement(xy=tpos[:2], rim_z=tray_rim_height(tpos, CATALOGUE[cfg.target.kind]),
                         target_yaw=float(per.target_yaw))

    def carry_goal(self, ctx: PlanContext) -> tuple[np.ndarray, np.ndarray]:
        """(object centre while carried, extra rotation about the vertical)."""
        xy = ctx.placement.xy
        return np.array([xy[0], xy[1], ctx.grasp.table_z + ctx.cfg.motion.carry_height]), np.eye(3)

    def manipulate(self, ctx: PlanContext, p: np.ndarray, R: np.ndarray, carry_obj: np.ndarray) -> ManipulationGenerator:
        """The manipulation phase (a generator of segments returning the palm pose it ends at). By
        default ("none") the hand holds the grasp; a manipulation end-point is followed over the
        reference's manipulation segment."""
        man, ref = ctx.cfg.manipulation, ctx.ref
        span = None if man.kind == "none" else (ref.tau_grasp, ref.tau_manip)
        yield Hold("manipulate", max(man.duration, 0.05), held=True, tau_span=span)
        return p, R

    @abstractmethod
    def place_goal(self, ctx: PlanContext, carry_obj: np.ndarray) -> np.ndarray:
        """Where the carried object's centre goes down (world frame, m)."""

    # ---------------------------------------------------------------- the plan
    def plan(self, ctx: PlanContext) -> PlanGenerator:
        """The common sequence (module docstring), as typed segments."""
        mo, ref, g, cfg = ctx.cfg.motion, ctx.ref, ctx.grasp, ctx.cfg

        def move(phase: str, p0, R0, p1, R1, speed: float | None = None, **kw: Any) -> Move:
            return Move(phase, p0, R0, p1, R1, move_duration(p0, R0, p1, R1, speed or mo.speed), **kw)

        p0, R0 = ctx.home
        yield move("approach", p0, R0, g.p_pre, g.R, tau=(0.0, ref.tau_pre))
        yield move("descend", g.p_pre, g.R, g.p_grasp, g.R, mo.speed * 0.5, tau=(ref.tau_pre, ref.tau_pre))
        yield CloseHand(cfg.grasp.close_time, (ref.tau_pre, ref.tau_grasp))
        yield Squeeze(ref.tau_grasp, open_loop=cfg.grasp.open_loop_squeeze)
        up = np.array([0.0, 0.0, 1.0])
        p_lift = g.p_grasp + up * mo.lift_height
        carry_speed = mo.carry_speed or mo.speed
        yield move("lift", g.p_grasp, g.R, p_lift, g.R, carry_speed * 0.6, held=True)
        carry_obj, Rz = self.carry_goal(ctx)
        R_carry = Rz @ g.R
        p_carry = carry_obj - R_carry @ g.obj_in_palm
        yield move("carry", p_lift, g.R, p_carry, R_carry, carry_speed, held=True)
        p_m, R_m = yield from self.manipulate(ctx, p_carry, R_carry, carry_obj)
        place_obj = self.place_goal(ctx, carry_obj)
        if self.reperceive and ctx.can_look:
            seen = yield Look(carry_obj)
            if seen is not None:   # correct the placement for the object's shift in the hand
                p_m2 = p_m + (carry_obj - np.array([seen[0], seen[1], carry_obj[2]]))
                yield move("manipulate", p_m, R_m, p_m2, R_m, mo.speed * 0.5, held=True)
                p_m = p_m2
        p_place = p_m + (place_obj - carry_obj)
        yield move("place", p_m, R_m, p_place, R_m, mo.speed * 0.5, held=True)
        yield Release()
        p_ret = p_place + up * mo.approach_height
        if self.style == "side":
            p_ret = p_place - g.n_w * mo.approach_height + np.array([0.0, 0.0, 0.03])
        yield move("retreat", p_place, R_m, p_ret, R_m)
        yield Hold("done", self.settle_after)

    # ---------------------------------------------------------------- the verdict
    @abstractmethod
    def success(self, truth: dict[str, Any], scene: SceneSpec, cfg: TaskConfig) -> Outcome:
        """The outcome from the episode's ground truth (`ks_cli.sim.env.SimEnv.truth`), after the episode."""
