"""The robot's policy: what it senses in, one `Command` out, every control step.

`SynergyPolicy.act(obs)` maps an `Observation` (encoders, fingertip sensors, the palm and pad poses
by forward kinematics, a depth frame when one was asked for) to a `Command` (arm joint targets,
hand joint targets and motor currents, the phase, whether to capture a depth frame next). It
never reads the simulator: what it knows of the world is what it perceived (`ks_cli.tasks.perceiver`)
and what it senses.

The first call perceives the scene from the reset's depth frame and plans: the hand (`plan_hand`:
Eq. 7 + the KMP reference of Eq. 2), the arm's grasp (`plan_grasp`), the placement, and the task's
plan, a generator of typed segments (`ks_cli.tasks.plan`). Each segment is run by a small
generator of the policy's own (`_run_move`, `_run_hold`, `_run_close`, `_run_squeeze`,
`_run_release`, `_run_look`) that yields the step's `Target` (palm pose, the reference's time,
whether the object is held); `ks_cli.tasks.control_step.ControlStep` turns a target and the
observation into the command (arm IK, the synergy hand law with the tactile regulation of Eq. 11,
the motor currents). When the plan is done, `act` returns None.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.control.ik import largest_change
from ks_cli.control.mapping import posture
from ks_cli.control.synergy import SynergyReference, min_jerk
from ks_cli.sim.env import Command, Observation
from ks_cli.tasks.base import PlanContext, Task
from ks_cli.tasks.control_step import ControlStep, Target
from ks_cli.tasks.motion import PalmPath
from ks_cli.tasks.perceived_scene import PerceivedScene
from ks_cli.tasks.plan import Close, Hold, Look, Move, Release, Segment, Squeeze
from ks_cli.tasks.planning import GraspPose, HandPlan, biased_width, ik_to, plan_grasp, plan_hand, robot_mask
from ks_cli.tasks.task_config import TaskConfig
from ks_cli.transforms import quat_wxyz_from_matrix


@dataclass(frozen=True)
class PolicyOptions:
    """Switches of the policy: touch (tactile regulation) or the fixed open-loop squeeze (m; None:
    the config's), the KMP kernel of the reference, the hand's actuation (``"current"``: motor
    currents; ``"position"``: joint servos) and the force-to-current network (None: analytic)."""

    tactile: bool = True
    open_loop_squeeze: float | None = None
    kernel: str = "cauchy"
    actuation: str = "current"
    motor_network: Any = None
    size_bias: float = 0.0   # m added to the perceived object width (a study condition's sensing error)


class SynergyPolicy:
    """The policy of one episode (module docstring).

    Parameters
    ----------
    task, cfg, hand, ref : the task, its config, the hand, the synergy reference of the object class.
    palm_fk : ``q (7,) -> (p (3,), R (3, 3), J (6, 7))``, the robot's own kinematic model of the palm.
    hand_model : the robot's `ks_cli.control.hand_model.HandModel` (None: the generated hand's).
    arm : the arm's (home posture, lower, upper joint limits) (rad; None: the generated Panda's).
    dt : control period (s).
    perceiver : a `ks_cli.tasks.perceiver.Perceiver` (camera perception) or an `OraclePerceiver`
        (the ground-truth oracle, labelled as such); only a camera perceiver can look at the held object.
    """

    def __init__(self, task: Task, cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, *, palm_fk: Any,
                 dt: float, options: PolicyOptions = PolicyOptions(), perceiver: Any = None, hand_model: Any = None,
                 arm: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> None:
        from ks_cli.control.arm_kinematics import PANDA_HOME, PANDA_LOWER, PANDA_UPPER

        self.task, self.cfg, self.hand, self.ref, self.opt = task, cfg, hand, ref, options
        self.palm_fk, self.dt, self.perceiver = palm_fk, float(dt), perceiver
        home, lower, upper = arm if arm is not None else (PANDA_HOME, PANDA_LOWER, PANDA_UPPER)
        self.q_home = np.asarray(home, dtype=float).copy()
        self.q_lower, self.q_upper = lower, upper
        self.home_hand = np.clip(ref.theta0, hand.lower, hand.upper)
        self.step_law = ControlStep(cfg, hand, ref, options, palm_fk, dt, self.q_home, self.home_hand,
                                    hand_model=hand_model, q_limits=(lower, upper))
        self.metrics: dict[str, Any] = {}
        self.perceived: PerceivedScene | None = None
        self.hand_plan: HandPlan | None = None
        self.grasp: GraspPose | None = None
        self.context: PlanContext | None = None
        self.perception_time = 0.0
        self.act_time = 0.0   # s in act(): perception, planning, the segments, the control law
        self._plan: Iterator[Segment] | None = None
        self._runner: Iterator[Target] | None = None
        self._look: np.ndarray | None = None
        self._close_tau: float | None = None   # where a guarded close stopped (None: it ran to e_g)

    @property
    def initial_posture(self) -> tuple[np.ndarray, np.ndarray]:
        """(arm joints (7,), hand joints (J,)) the episode starts from (rad)."""
        return self.q_home.copy(), self.home_hand.copy()

    @property
    def phase(self) -> str:
        return self.step_law.phase

    # ------------------------------------------------------------------ the step
    def act(self, obs: Observation) -> Command | None:
        """The command of this control step, or None when the plan is done."""
        t0 = time.perf_counter()
        try:
            return self._act(obs)
        finally:
            self.act_time += time.perf_counter() - t0

    def _act(self, obs: Observation) -> Command | None:
        if self._plan is None:
            self._start(obs)
        while True:
            if self._runner is not None:
                try:
                    target = self._runner.send(obs)
                    return self.step_law.command(target, obs)
                except StopIteration:
                    self._runner = None
            try:
                seg = self._plan.send(self._look) if self._look is not None else next(self._plan)
            except StopIteration:
                return None
            self._look = None
            self._runner = self._runner_of(seg, obs)
            next(self._runner)   # primed: the first send() gives its first target

    def telemetry(self) -> dict[str, Any]:
        """What the policy commanded and estimated at the last step (the episode log's part of it)."""
        return self.step_law.telemetry()

    # ------------------------------------------------------------------ perceive and plan
    def _start(self, obs: Observation) -> None:
        t0 = time.perf_counter()
        per = self.perceiver.scene(obs.cloud)
        per = biased_width(per, self.cfg.object.kind, self.opt.size_bias)
        self.perception_time += time.perf_counter() - t0
        self.perceived = per
        cfg, hand, ref, task = self.cfg, self.hand, self.ref, self.task
        hp = plan_hand(per, cfg, hand, ref, task.style, self.opt.kernel,
                       via_points=lambda mp: task.via_points(mp, ref, cfg), hand_model=self.step_law.hand_model)
        self.hand_plan = hp
        self.step_law.plan(hp, per)

        def ik(p: np.ndarray, R: np.ndarray, q0: np.ndarray) -> np.ndarray:
            return ik_to(self.palm_fk, p, R, q0, self.q_lower, self.q_upper, self.q_home)

        g = plan_grasp(per, cfg, hand, self.step_law.hand_model, ref, hp, task.style, self.palm_fk, self.q_home,
                       self.q_lower, self.q_upper, reach_check=lambda pose: task.reach_check(pose, per, cfg, ik))
        self.grasp = g
        p0, R0, _ = self.palm_fk(self.q_home)
        ctx = PlanContext(cfg=cfg, ref=ref, per=per, hand=hp, grasp=g, placement=task.placement(per, g, cfg),
                          home=(p0, R0), tactile=self.opt.tactile, can_look=self.perceiver.can_look)
        self.context = ctx
        self._plan = task.plan(ctx)

    # ------------------------------------------------------------------ the segments
    def _runner_of(self, seg: Segment, obs: Observation) -> Iterator[Target]:
        if isinstance(seg, Move):
            return self._run_move(seg, obs)
        if isinstance(seg, Hold):
            return self._run_hold(seg, obs)
        if isinstance(seg, Close):
            return self._run_close(seg, obs)
        if isinstance(seg, Squeeze):
            return self._run_squeeze(seg, obs)
        if isinstance(seg, Release):
            return self._run_release(seg, obs)
        if isinstance(seg, Look):
            return self._run_look(seg, obs)
        raise TypeError(f"unknown plan segment {seg!r}")

    def _run_move(self, seg: Move, obs: Observation) -> Iterator[Target]:
        """Along the palm path; ends 0.1 s after the path's end (the arm settles)."""
        off = self.step_law.obj_in_palm if seg.held else None
        path = PalmPath(np.asarray(seg.p0, float), quat_wxyz_from_matrix(seg.R0), np.asarray(seg.p1, float),
                        quat_wxyz_from_matrix(seg.R1), seg.duration, off)
        t0 = obs.t
        yield None   # primed
        while True:
            t = obs.t - t0
            p, R, u, accel = path.at(t)
            ta = None if seg.tau is None else seg.tau[0] + min(u, 1.0) * (seg.tau[1] - seg.tau[0])
            obs = yield Target(seg.phase, p, R, ta, seg.held, accel)
            if u >= 1.0 and t >= seg.duration + 0.1:
                return

    def _run_hold(self, seg: Hold, obs: Observation) -> Iterator[Target]:
        """The palm where it is commanded; the reference over ``tau_span`` (min-jerk)."""
        p, R, _ = self.palm_fk(self.step_law.q_cmd)
        pour = seg.regime == "pour" and self.opt.tactile
        if pour:
            self.step_law.ctrl.set_mode("pour", pour_force=float(self.cfg.grasp.force_max))
        t0 = obs.t
        yield None
        while obs.t - t0 < seg.duration:
            u = (obs.t - t0) / max(seg.duration, 1e-9)
            ta = None if seg.tau_span is None else seg.tau_span[0] + min_jerk(u) * (seg.tau_span[1] - seg.tau_span[0])
            obs = yield Target(seg.phase, p, R, ta, seg.held)
        if pour:
            self.step_law.ctrl.set_mode("hold")

    def _run_close(self, seg: Close, obs: Observation) -> Iterator[Target]:
        """Close along the reference from the pre-grasp to e_g, the palm at the grasp pose.

        The close is shared by every arm. With ``[grasp] close_speed`` > 0 it is time-warped so that
        no grasping joint is commanded faster than that (rad/s): the plan's min-jerk close reaches
        ~0.9 rad/s where the fingers meet a grape, and the impact alone then loads a soft berry
        past its break limit (docs/tasks.md "Soft produce"); Romano et al. (2011) close at a constant
        low speed until contact for the same reason.

        With touch, a guarded close stops where a grasping pad senses more than ``[grasp]
        contact_force`` on two consecutive steps (the slip-aware regulator without it: its
        ``[slip] floor``), and the squeeze (the force loop) takes the fingers on from the posture
        reached, not from the planned e_g that a few millimetres of perceived size put inside a soft
        object."""
        g, gcfg = self.grasp, self.cfg.grasp
        guard = float(gcfg.contact_force) if gcfg.contact_force > 0 else (
            float(self.cfg.slip.floor) if gcfg.regulation == "slip" else 0.0)
        guarded = self.opt.tactile and guard > 0.0
        cap = float(gcfg.close_speed) * self.dt   # rad per control step
        ctrl, ref, hand = self.step_law.ctrl, self.ref, self.hand
        joints = self.step_law.grasp_joints

        def theta(tau: float) -> np.ndarray:
            return posture(ctrl.plan.mean(tau), ref.E, ref.theta0, hand.lower, hand.upper)[joints]

        def tau_of(u: float) -> float:
            return seg.tau[0] + min_jerk(min(u, 1.0)) * (seg.tau[1] - seg.tau[0])

        # two consecutive readings above the guard (one with the slip regulator's legacy floor guard)
        need = 2 if gcfg.contact_force > 0 else 1
        t0, u, above = obs.t, 0.0, 0
        th = theta(tau_of(0.0)) if cap > 0 else None
        yield None
        while True:
            if th is None:   # the plan's close: by time
                if obs.t - t0 >= seg.duration:
                    return
                u = (obs.t - t0) / seg.duration
            tau = tau_of(u)
            if guarded:
                above = above + 1 if float(self.step_law.sensed_contacts(obs)[:, 0].max()) > guard else 0
                if above >= need:
                    self._close_tau = tau   # touched: the squeeze starts here
                    return
            obs = yield Target(seg.phase, g.p_grasp, g.R, tau, False)
            if th is not None:   # the speed cap: the next step moves no grasping joint by more than cap
                if u >= 1.0:
                    return
                du = self.dt / seg.duration
                th_next = theta(tau_of(u + du))
                move = largest_change(th_next, th)
                if move > cap:
                    du *= cap / move
                    th_next = theta(tau_of(u + du))
                u, th = u + du, th_next

    def _run_squeeze(self, seg: Squeeze, obs: Observation) -> Iterator[Target]:
        """Touch: regulate until the grip settles above its floor. Fixed: ramp the squeeze in."""
        g, law, ctrl = self.grasp, self.step_law, self.step_law.ctrl
        tactile = self.opt.tactile
        tau = seg.tau if self._close_tau is None else self._close_tau   # a guarded close ended early
        squeeze = seg.open_loop if self.opt.open_loop_squeeze is None else self.opt.open_loop_squeeze
        ctrl.set_mode("grip" if tactile else "fixed")
        t1, settled = obs.t, 0.0
        yield None
        while True:
            t = obs.t - t1
            if not tactile:
                ctrl.set_squeeze(squeeze * min_jerk(t / seg.ramp))
                if t > seg.fixed_time:
                    break
            else:   # the contact sensed at the previous step
                floor = ctrl.settled_grip()
                settled = settled + self.dt if ctrl.grip_force(law.contact) > seg.settle_fraction * floor else 0.0
                if settled > seg.settle_time or t > seg.timeout:
                    break
            obs = yield Target(seg.phase, g.p_grasp, g.R, tau, False)
        ctrl.set_mode("hold" if tactile else "fixed")
        law.grasped(g.obj_in_palm)

    def _run_release(self, seg: Release, obs: Observation) -> Iterator[Target]:
        """Fade the squeeze and open the hand, the palm where it is commanded."""
        p, R, _ = self.palm_fk(self.step_law.q_cmd)
        ctrl = self.step_law.ctrl
        ctrl.begin_release()
        t0 = obs.t
        yield None
        while obs.t - t0 < seg.duration:
            ctrl.release_step(min_jerk((obs.t - t0) / seg.fade))
            obs = yield Target(seg.phase, p, R, None, False)
        ctrl.set_mode("open")

    def _run_look(self, seg: Look, obs: Observation) -> Iterator[Target]:
        """One still step with a depth frame asked for; the held object found in it (robot points
        removed), or None. Its centre goes to the plan."""
        p, R, _ = self.palm_fk(self.step_law.q_cmd)
        yield None
        obs = yield Target(seg.phase, p, R, None, True, capture=True)
        t0 = time.perf_counter()
        geom, hand = self.step_law.hand_model, self.hand
        seen = self.perceiver.held_object(
            obs.cloud, lambda pts: robot_mask(pts, hand, geom, obs.hand_q, obs.palm_pos, obs.palm_rot), seg.expected)
        self.perception_time += time.perf_counter() - t0
        self.metrics["reperceived"] = seen is not None
        if seen is not None:
            self.metrics["replace_correction"] = float(np.linalg.norm(seen[:2] - np.asarray(seg.expected)[:2]))
        self._look = seen
