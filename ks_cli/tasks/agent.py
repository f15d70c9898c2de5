"""The robot's side of an episode: the per-step control and the phases.

An `Agent` drives a `ks_cli.sim.env.SimEnv` from what it senses (`Observation`) and what it
perceived (`PerceivedScene`). Every control step: one damped least-squares IK step of the arm
on its *commanded* posture (the arm's position servos track it), the hand law of
`ks_cli.control.synergy.SynergyController` (Eq. 7 posture of the KMP reference plus the tactile
squeeze, Eq. 11), the motor currents of a current-driven hand (`ks_cli.control.current_law`)
and one `SimEnv.step`. The task module (`ks_cli.tasks.egg`, ...) sequences the phases through
`move`, `hold_for`, `grasp` and `release`. The planning is `ks_cli.tasks.planning`, the log and
summary `ks_cli.tasks.recording`, the palm motions `ks_cli.tasks.motion`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.control.fast_numpy import einsum
from ks_cli.control.grasp import grip_weights
from ks_cli.control.ik import dls_step, rotation_error, vec_norm
from ks_cli.control.mapping import FINGER_ORDER, posture
from ks_cli.control.synergy import (
    ObjectPrior,
    SynergyController,
    SynergyReference,
    contact_frame_forces,
    min_jerk,
    sensed_contact_forces,
    wrench_need,
)
from ks_cli.sim.env import Command, EpisodeFailure, Observation, SimEnv
from ks_cli.sim.task_config import TaskConfig
from ks_cli.tasks.log import EpisodeLog
from ks_cli.tasks.motion import MIN_JERK_EPS, Move  # noqa: F401  (re-exported)
from ks_cli.tasks.planning import GraspPlanning
from ks_cli.tasks.recording import EpisodeRecording
from ks_cli.transforms import quat_wxyz_from_matrix

IK_SETTLED = 1e-6   # rad: a DLS step that moves no joint by more than this has converged (`Agent.step`)


@dataclass
class AgentOptions:
    tactile: bool = True
    log_rate: float = 100.0
    open_loop_squeeze: float | None = None   # --no-tactile squeeze (m); None: the config's
    kernel: str = "cauchy"
    actuation: str = "current"   # the hand's motors take currents (`ks_cli.control.current_law`); "position": servos
    motor_network: Any = None     # the calibrated ForceToCurrentMLP (None: the analytic J_h K_m I)


class Agent(GraspPlanning, EpisodeRecording):
    """Plans and executes one episode on an environment (module docstring)."""

    def __init__(self, env: SimEnv, cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, style: str,
                 options: AgentOptions) -> None:
        from ks_cli.control.arm_kinematics import PANDA_HOME, PANDA_LOWER, PANDA_UPPER
        from ks_cli.control.hand_geometry import hand_geometry

        self.env, self.cfg, self.hand, self.ref, self.style, self.opt = env, cfg, hand, ref, style, options
        self.geom = hand_geometry(hand)
        self.grasp_idx = np.array([FINGER_ORDER.index(f) for f in cfg.grasp.fingers])
        self._grasp_list = self.grasp_idx.tolist()
        self.grip_w = grip_weights(cfg.grasp.fingers)
        self.prior = ObjectPrior(mass=cfg.object.mass, friction=cfg.object.friction, force_limit=cfg.object.force_limit)
        self.q_home = PANDA_HOME.copy()
        self.q_lower, self.q_upper = PANDA_LOWER, PANDA_UPPER
        self.q_cmd = self.q_home.copy()
        self.log = EpisodeLog()
        self._next_log = 0.0
        self.metrics: dict[str, Any] = {}
        self.obj_in_palm_est: np.ndarray | None = None
        self.ctrl: SynergyController | None = None
        self.contact = np.zeros((len(self.grasp_idx), 3))
        self.controller_time = 0.0
        self._f_wrench = 0.0
        self._steps = 0
        self._ik_last: tuple[np.ndarray, np.ndarray, bool] | None = None   # (target p, R, settled) of the last IK step
        self.obs: Observation | None = None
        self.video: Any = None   # a ks_cli.sim.video.FrameWriter, or None
        self.current_law: Any = None
        self.current_cmd = np.zeros(hand.n_joints)
        self._force_err: list[np.ndarray] = []
        self._net_vs_analytic: list[np.ndarray] = []
        self._contact_posture: tuple[np.ndarray, np.ndarray] | None = None   # (encoders, reference) at force onset
        if options.actuation == "current":
            from ks_cli.control.current_law import CurrentLaw
            from ks_cli.control.motor import motor_params

            self.current_law = CurrentLaw(hand, motor_params(hand), self.grasp_idx, kp=hand.servo.kp,
                                          kv=hand.servo.kv, network=options.motor_network,
                                          grip_weights=self.grip_w)

    # ------------------------------------------------------------------ estimates from sensing
    def object_centre_estimate(self) -> np.ndarray:
        """The perceived centre until the grasp, then the grasp centre carried by the palm (FK)."""
        if self.obj_in_palm_est is None:
            return self.obj_est
        return self.obs.palm_pos + self.obs.palm_rot @ self.obj_in_palm_est

    def sensed_contacts(self) -> np.ndarray:
        obs = self.obs
        # the numbers of the numpy form below, in Python floats (for one pad numpy's einsum takes
        # another kernel, whose last bits differ: that case keeps the numpy form)
        if 2 <= len(self._grasp_list) <= 8:
            return sensed_contact_forces(obs.tactile, obs.pad_rot, obs.pad_pos, self._grasp_list,
                                         self.object_centre_estimate())
        gi = self.grasp_idx
        local = obs.tactile[gi][:, [1, 2, 0]]
        fw = einsum("pij,pj->pi", obs.pad_rot[gi], local)
        return contact_frame_forces(fw, obs.pad_pos[gi], self.object_centre_estimate())

    # ------------------------------------------------------------------ phases
    def start(self, settle_time: float) -> None:
        hand0 = np.clip(self.ref.theta0, self.hand.lower, self.hand.upper)
        self.theta_cmd = hand0
        self.obs = self.env.reset(self.q_home, hand0, settle_time)

    def move(self, phase: str, p0, R0, p1, R1, *, tau: tuple[float, float] | None = None, held: bool = False,
             speed: float | None = None, duration: float | None = None) -> None:
        speed = speed or self.cfg.motion.speed
        dist = float(np.linalg.norm(np.asarray(p1) - np.asarray(p0)))
        ang = float(np.arccos(np.clip((np.trace(np.asarray(R0).T @ np.asarray(R1)) - 1) / 2, -1, 1)))
        dur = duration if duration is not None else max(1.875 * dist / speed, 1.875 * ang / 1.5, 0.3)
        off = self.obj_in_palm_est if held else None
        mv = Move(np.asarray(p0, float), quat_wxyz_from_matrix(R0), np.asarray(p1, float), quat_wxyz_from_matrix(R1),
                  dur, off)
        t0 = self.obs.t
        while True:
            t = self.obs.t - t0
            p, R, u = mv.at(t)
            ta = None if tau is None else tau[0] + min(u, 1.0) * (tau[1] - tau[0])
            self.step(phase, p, R, tau=ta, held=held, accel=mv.accel(t))
            if u >= 1.0 and t >= dur + 0.1:
                break

    def hold_for(self, phase: str, duration: float, *, held: bool, tau_span: tuple[float, float] | None = None) -> None:
        p, R, _ = self.env.palm_fk(self.q_cmd)
        t0 = self.obs.t
        while self.obs.t - t0 < duration:
            u = (self.obs.t - t0) / max(duration, 1e-9)
            ta = None if tau_span is None else tau_span[0] + min_jerk(u) * (tau_span[1] - tau_span[0])
            self.step(phase, p, R, tau=ta, held=held)

    def grasp(self) -> None:
        """Close the hand along the reference to e_g, then squeeze (regulated or fixed)."""
        cfg, ref, ctrl = self.cfg, self.ref, self.ctrl
        g = cfg.grasp
        t0 = self.obs.t
        p, R = self.p_grasp, self.R_grasp
        while self.obs.t - t0 < g.close_time:
            u = (self.obs.t - t0) / g.close_time
            self.step("grasp", p, R, tau=ref.tau_pre + min_jerk(u) * (ref.tau_grasp - ref.tau_pre))
        t1 = self.obs.t
        settled = 0.0
        squeeze = g.open_loop_squeeze if self.opt.open_loop_squeeze is None else self.opt.open_loop_squeeze
        ctrl.mode = "grip" if self.opt.tactile else "fixed"
        while True:
            t = self.obs.t - t1
            if not self.opt.tactile:
                ctrl.s = squeeze * min_jerk(t / 0.3)
                if t > 0.5:
                    break
            else:
                settled = settled + self.env.dt if ctrl.grip_force(self.contact) > 0.9 * g.force_min else 0.0
                if settled > 0.15 or t > 2.0:
                    break
            self.step("grasp", p, R, tau=ref.tau_grasp)
        ctrl.mode = "hold" if self.opt.tactile else "fixed"
        self.obj_in_palm_est = self.obj_in_palm_planned

    def release(self) -> None:
        ctrl = self.ctrl
        t0 = self.obs.t
        p, R, _ = self.env.palm_fk(self.q_cmd)
        ctrl.mode = "release"
        s0 = ctrl.s
        e_hold = ctrl.e_cmd - ctrl.squeeze_e(s0)
        while self.obs.t - t0 < 0.5:
            u = min_jerk((self.obs.t - t0) / 0.4)
            ctrl.s = s0 * (1 - u)
            ctrl.release_e = e_hold + u * (self.e_open - e_hold)
            self.step("release", p, R, tau=None)
        ctrl.mode = "open"

    # ------------------------------------------------------------------ one control step
    def step(self, phase: str, p_t: np.ndarray, R_t: np.ndarray, *, tau: float | None, held: bool = False,
             accel: np.ndarray | None = None) -> None:
        t_c = time.perf_counter()
        env, ctrl = self.env, self.ctrl
        last = self._ik_last
        # the arm holds its joint targets while its target pose stays put and the last DLS step had
        # converged (moved no joint by more than IK_SETTLED rad): the step would only creep along
        # the null space; any new target pose runs the step again
        if not (last is not None and last[2] and np.array_equal(last[0], p_t) and np.array_equal(last[1], R_t)):
            pc, Rc, J = env.palm_fk(self.q_cmd)
            ep, er = p_t - pc, rotation_error(Rc, R_t)   # pose_error's parts (unit gains, no caps)
            ep_n, er_n = vec_norm(ep), vec_norm(er)
            err = np.concatenate((ep, er))
            if ep_n > 0.03 or er_n > 0.3:
                raise EpisodeFailure("unreachable", f"arm cannot follow the '{phase}' motion (tracking error "
                                     f"{ep_n * 1000:.0f} mm, {np.degrees(er_n):.0f} deg)")
            if ep_n > 0.02:
                err[:3] *= 0.02 / ep_n
            if er_n > 0.1:
                err[3:] *= 0.1 / er_n
            q_new = dls_step(J, err, self.q_cmd, self.q_lower, self.q_upper, damping=0.02, max_step=0.05,
                             q_rest=self.q_home, null_gain=0.004)
            settled = max(map(abs, (q_new - self.q_cmd).tolist())) < IK_SETTLED
            self.q_cmd = q_new
            self._ik_last = (np.array(p_t, dtype=float), np.array(R_t, dtype=float), settled)
        theta = self.theta_cmd
        if ctrl is not None:
            self.contact = self.sensed_contacts()
            if held and ctrl.mode in ("hold", "pour") and (self._steps % 5 == 0):
                self._f_wrench = wrench_need(self.obs.pad_pos[self.grasp_idx], self.object_centre_estimate(),
                                             self.prior, accel, self.cfg.grasp.margin_target)
            theta = ctrl.update(self.contact, tau=tau, tactile=self.opt.tactile,
                                wrench_need=self._f_wrench if held else 0.0)
            self.theta_cmd = theta
        current = None
        if self.current_law is not None:
            law, obs = self.current_law, self.obs
            if ctrl is not None and self.opt.tactile and ctrl.mode in ("grip", "hold", "pour"):
                f_des = law.desired_forces(ctrl.regulator.target_, self.grip_w, self.contact[:, 0])
                surface = posture(ctrl.e_cmd - ctrl.squeeze_e(ctrl.s), self.ref.E, self.ref.theta0, self.hand.lower,
                                  self.hand.upper)   # the reference posture on the surface, no squeeze
                # the soft position loop holds the posture the encoders read when the force loop took
                # over (plus the reference's later changes, e.g. the manipulation via-point), not the
                # planned surface posture: a perceived size off by a millimetre would otherwise hide a
                # squeeze in the impedance that the force loop cannot take back
                if self._contact_posture is None:
                    self._contact_posture = (obs.hand_q.copy(), surface.copy())
                surface = self._contact_posture[0] + (surface - self._contact_posture[1])
                current = law.force(f_des, self.contact[:, 0], surface, obs.hand_q, obs.hand_qdot, env.dt)
                self._force_err.append(law.force_error_.copy())
                if law.network is not None and law.checked_:
                    self._net_vs_analytic.append(law.network_[law.force_joints] - law.analytic_[law.force_joints])
            else:
                self._contact_posture = None
                current = law.position(theta, obs.hand_q, obs.hand_qdot)
            self.current_cmd = current
        env.monitors.expect_held(held, self.grasp_idx)
        self.controller_time += time.perf_counter() - t_c
        self.obs = env.step(Command(self.q_cmd.copy(), theta, current), phase)
        self._steps += 1
        if self.video is not None:
            self.video.maybe_write(env.data)
        if self.obs.t >= self._next_log:
            self._record(phase)
            self._next_log += 1.0 / self.opt.log_rate
