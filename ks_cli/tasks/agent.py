"""The robot's side of an episode: grasp planning, Cartesian moves, the control step, the log.

An `Agent` drives a `ks_cli.sim.env.SimEnv` from what it senses (`Observation`) and what it
perceived (`PerceivedScene`). Every control step: one damped least-squares IK step of the arm
on its *commanded* posture (the arm's position servos track it), the hand law of
`ks_cli.control.synergy.SynergyController` (Eq. 7 posture of the KMP reference plus the tactile
squeeze, Eq. 11) and one `SimEnv.step`. The task module (`ks_cli.tasks.egg`, ...) sequences the
phases through `move`, `hold_for`, `grasp` and `release`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.control.grasp import RegulatorConfig, friction_margin, grip_weights
from ks_cli.control.ik import dls_step, pose_error, rotation_error, slerp_quat, vec_norm
from ks_cli.control.mapping import FINGER_ORDER, default_fingertips, default_pad_normals, map_grasp, posture
from ks_cli.control.synergy import (
    ObjectPrior,
    SynergyController,
    SynergyPlan,
    SynergyReference,
    contact_frame_forces,
    min_jerk,
    wrench_need,
)
from ks_cli.sim.env import Command, EpisodeFailure, Observation, SimEnv
from ks_cli.sim.task_config import TaskConfig
from ks_cli.tasks.log import PHASES, EpisodeLog
from ks_cli.tasks.scene import PerceivedScene
from ks_cli.transforms import matrix_from_quat_wxyz, quat_wxyz_from_matrix

MIN_JERK_EPS = 1e-9


@dataclass
class Move:
    """A palm motion from (p0, q0) to (p1, q1) (quaternions w-first) over ``duration`` seconds.

    With ``offset`` (a palm-frame vector from the palm to the held object's centre) the object's
    centre moves on the straight line while the hand turns about it (no swing of the object)."""

    p0: np.ndarray
    q0: np.ndarray
    p1: np.ndarray
    q1: np.ndarray
    duration: float
    offset: np.ndarray | None = None
    _ends: tuple[np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False)
    _R_fixed: np.ndarray | None = field(default=None, init=False, repr=False)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        u = t / max(self.duration, MIN_JERK_EPS)
        s = min_jerk(u)
        if self._R_fixed is not None:
            R = self._R_fixed.copy()
        else:
            R = matrix_from_quat_wxyz(slerp_quat(self.q0, self.q1, s))
            if np.array_equal(self.q0, self.q1):
                # no turn: slerp gives q0 / |q0| for every s >= 0 (q1 - q0 is exactly 0), the same
                # rotation every step of the move
                self._R_fixed = R.copy()
        if self.offset is None:
            return self.p0 + s * (self.p1 - self.p0), R, u
        if self._ends is None:   # the object centre's end points, the same every step of the move
            self._ends = (self.p0 + matrix_from_quat_wxyz(self.q0) @ self.offset,
                          self.p1 + matrix_from_quat_wxyz(self.q1) @ self.offset)
        c0, c1 = self._ends
        return c0 + s * (c1 - c0) - R @ self.offset, R, u

    def accel(self, t: float) -> np.ndarray:
        """Commanded Cartesian acceleration (m/s^2)."""
        T_ = max(self.duration, MIN_JERK_EPS)
        u = min(max(t / T_, 0.0), 1.0)
        sdd = (60 * u - 180 * u * u + 120 * u ** 3) / (T_ * T_)
        return sdd * (self.p1 - self.p0)


@dataclass
class AgentOptions:
    tactile: bool = True
    log_rate: float = 100.0
    open_loop_squeeze: float | None = None   # --no-tactile squeeze (m); None: the config's
    kernel: str = "cauchy"
    actuation: str = "current"   # the hand's motors take currents (`ks_cli.control.current_law`); "position": servos
    motor_network: Any = None     # the calibrated ForceToCurrentMLP (None: the analytic J_h K_m I)


class Agent:
    """Plans and executes one episode on an environment (module docstring)."""

    def __init__(self, env: SimEnv, cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, style: str,
                 options: AgentOptions) -> None:
        from ks_cli.control.arm_kinematics import PANDA_HOME, PANDA_LOWER, PANDA_UPPER
        from ks_cli.control.hand_geometry import hand_geometry

        self.env, self.cfg, self.hand, self.ref, self.style, self.opt = env, cfg, hand, ref, style, options
        self.geom = hand_geometry(hand)
        self.grasp_idx = np.array([FINGER_ORDER.index(f) for f in cfg.grasp.fingers])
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

    # ------------------------------------------------------------------ kinematics
    def ik_to(self, p: np.ndarray, R: np.ndarray, q0: np.ndarray, iters: int = 300) -> np.ndarray:
        q = q0.copy()
        for _ in range(iters):
            pc, Rc, J = self.env.palm_fk(q)
            err = pose_error(pc, Rc, p, R, max_pos=0.05, max_rot=0.2)
            if np.linalg.norm(err) < 1e-5:
                break
            q = dls_step(J, err, q, self.q_lower, self.q_upper, damping=0.05, q_rest=self.q_home, null_gain=0.05,
                         max_step=0.1)
        pc, Rc, _ = self.env.palm_fk(q)
        e = pose_error(pc, Rc, p, R)
        if np.linalg.norm(e[:3]) > 0.01 or np.linalg.norm(e[3:]) > 0.05:
            raise EpisodeFailure("unreachable", f"arm cannot reach the pose at {np.round(p, 3).tolist()} (IK error "
                                 f"{np.linalg.norm(e[:3]) * 1000:.0f} mm)")
        return q

    # ------------------------------------------------------------------ planning
    def plan_hand(self, per: PerceivedScene, via_fn: Any = None) -> None:
        """Eq. 7 mapping of the perceived width, the KMP plan through the via-points, the hand law.

        ``via_fn(agent)`` gives the task's extra (tau, e) via-points (the manipulation end-points)
        once the mapping is known; the pre-grasp opening and the grasp e_g are always via-points."""
        from ks_cli.sim.robot import hand_torque_limit

        cfg, hand, ref = self.cfg, self.hand, self.ref
        spec_w = 2.0 * float(np.sort(_class_half_extents(cfg.object.kind))[1])   # the class's nominal size
        width = per.object_width
        if width is None or not (0.7 * spec_w <= width <= 1.3 * spec_w):
            width = spec_w   # implausible size from one depth view: use the class's shape prior
        self.width_used = float(width)
        self.mapping = mp = map_grasp(width, ref.E, ref.theta0, hand.lower, hand.upper, default_fingertips(hand),
                                      pad_normals=default_pad_normals(hand), fingers=cfg.grasp.fingers,
                                      e_prior=ref.e_grasp)
        # squeeze beyond which the finger servos saturate (torque limit / stiffness)
        kp = hand.servo.kp
        dtheta = np.abs(ref.E @ mp.squeeze_direction) / max(mp.aperture_rate, 1e-9)   # rad per m, per joint
        s_max = float(0.9 * np.min(hand_torque_limit(hand) / kp / np.maximum(dtheta, 1e-9)))
        clearance = 0.025 if self.style == "top" else 0.03
        self.e_open = mp.squeeze(-clearance)
        # the closure runs along the grasp's closing direction de: via-points on the line from the
        # pre-grasp opening to e_g (min-jerk spaced), so that the fingers reach the surface together
        # wherever the demonstration's closure went in between
        closure = [(ref.tau_pre + u * (ref.tau_grasp - ref.tau_pre), self.e_open + min_jerk(u) * (mp.e_grasp - self.e_open))
                   for u in (0.25, 0.5, 0.75)]
        pts = [(ref.tau_pre, self.e_open), *closure, (ref.tau_grasp, mp.e_grasp)] + list(via_fn(self) if via_fn else [])
        pts.sort(key=lambda p: p[0])
        self.plan = SynergyPlan(ref, np.array([p[0] for p in pts]), np.vstack([p[1] for p in pts]),
                                kernel=self.opt.kernel)
        g = cfg.grasp
        reg = RegulatorConfig(force_min=g.force_min, force_max=g.force_max, force_limit=self.prior.force_limit,
                              safety=g.safety, margin_target=g.margin_target, gain=g.gain, max_rate=0.05)
        self.ctrl = SynergyController(ref, mp, self.plan, hand.lower, hand.upper, reg, self.prior, s_max=s_max,
                                      grip_weights=self.grip_w, e_open=self.e_open, dt=self.env.dt)

    def plan_grasp(self, per: PerceivedScene, extra_check: Any = None) -> None:
        """Grasp frame and arm postures of the pre-grasp and grasp (the first reachable candidate)."""
        from ks_cli.sim.tasks import grasp_axes, grasp_rotation
        from ks_cli.transforms import matrix_from_axis_angle

        cfg, mp = self.cfg, self.mapping
        tips = mp.fingertips
        others = [FINGER_ORDER.index(f) for f in cfg.grasp.fingers if f != "thumb"]
        u_p = tips[others].mean(axis=0) - tips[0]
        n_p = np.array([0.0, 0.0, 1.0])
        obj = np.asarray(per.object_pos, dtype=float).copy()
        self.obj_est = obj.copy()
        self.table_z = float(per.table_z)
        obj[2] += cfg.grasp.grasp_height
        self.grasp_centre = obj
        u_w0, n_w0 = grasp_axes(self.style, obj, per.long_axis)
        _, R_home, _ = self.env.palm_fk(self.q_home)
        postures = [self.e_open, mp.e_grasp, mp.squeeze(0.01)]
        cands = []
        for su in (1.0, -1.0):
            for sn in ((1.0, -1.0) if self.style == "side" else (1.0,)):
                R0 = grasp_rotation(u_p, n_p, su * u_w0, sn * n_w0)
                w_ax = np.cross(np.array([0.0, 0.0, 1.0]), su * u_w0)
                tilts = [(None, 0.0)] + [(ax, a) for ax in (su * u_w0, w_ax) for a in np.deg2rad([-15, 15, -30, 30])]
                for ax, a in tilts:
                    R = R0 if ax is None else matrix_from_axis_angle(ax, a) @ R0
                    clear = self.table_clearance(obj, R, postures)
                    raise_ = max(0.0, cfg.grasp.table_clearance - clear)
                    ang = float(np.arccos(np.clip((np.trace(R_home.T @ R) - 1) / 2, -1, 1)))
                    cost = raise_ / 0.003 + abs(a) / np.deg2rad(30) + 0.1 * ang
                    cands.append((cost, R, sn * n_w0, raise_))
        cands.sort(key=lambda c: c[0])
        last: EpisodeFailure | None = None
        for _, R, n_w, raise_ in cands[:8]:
            self.R_grasp = R
            g = obj + np.array([0.0, 0.0, raise_])
            self.p_grasp = g - R @ mp.center_palm
            self.n_w = n_w
            self.p_pre = self.p_grasp + np.array([0.0, 0.0, 1.0]) * cfg.motion.approach_height
            try:
                self.q_pre = self.ik_to(self.p_pre, R, self.q_home)
                self.q_grasp = self.ik_to(self.p_grasp, R, self.q_pre)
                if extra_check is not None:
                    extra_check(self)
                last = None
                self.grasp_raise = raise_
                break
            except EpisodeFailure as exc:
                last = exc
        if last is not None:
            raise last
        self.obj_in_palm_planned = self.R_grasp.T @ (self.obj_est - self.p_grasp)

    def table_clearance(self, obj: np.ndarray, R: np.ndarray, postures: list[np.ndarray]) -> float:
        """Smallest height (m) of any hand link capsule above the perceived table, hand at the grasp."""
        from ks_cli.control.kinematics import hand_link_frames

        low = np.inf
        for e in postures:
            th = posture(e, self.ref.E, self.ref.theta0, self.hand.lower, self.hand.upper)
            frames = hand_link_frames(self.hand, th, self.geom)
            for chain in self.geom.chains:
                for link in chain:
                    Tl = frames[link.name]
                    pts = link.capsule @ Tl[:3, :3].T + Tl[:3, 3]
                    z = (pts - self.mapping.center_palm) @ R.T[:, 2] + obj[2] - link.radius
                    low = min(low, float(z.min()))
        return low - self.table_z

    def robot_mask(self, points: np.ndarray) -> np.ndarray:
        """Points of the hand itself (link capsules at the encoder readings), `robot_point_mask`."""
        from ks_cli.control.kinematics import hand_link_frames
        from ks_cli.tasks.scene import robot_point_mask

        obs = self.obs
        frames = hand_link_frames(self.hand, np.clip(obs.hand_q, self.hand.lower, self.hand.upper), self.geom)
        segs, radii = [], []
        for chain in self.geom.chains:
            for link in chain:
                Tl = frames[link.name]
                segs.append(link.capsule @ Tl[:3, :3].T + Tl[:3, 3])
                radii.append(link.radius)
        return robot_point_mask(points, obs.palm_pos, obs.palm_rot, np.array(segs), np.array(radii),
                                palm_half_size=np.asarray(self.geom.palm_half_size, dtype=float))

    # ------------------------------------------------------------------ estimates from sensing
    def object_centre_estimate(self) -> np.ndarray:
        """The perceived centre until the grasp, then the grasp centre carried by the palm (FK)."""
        if self.obj_in_palm_est is None:
            return self.obj_est
        return self.obs.palm_pos + self.obs.palm_rot @ self.obj_in_palm_est

    def sensed_contacts(self) -> np.ndarray:
        obs, gi = self.obs, self.grasp_idx
        local = obs.tactile[gi][:, [1, 2, 0]]
        fw = np.einsum("pij,pj->pi", obs.pad_rot[gi], local)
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
        self.q_cmd = dls_step(J, err, self.q_cmd, self.q_lower, self.q_upper, damping=0.02, max_step=0.05,
                              q_rest=self.q_home, null_gain=0.004)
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
                if law.network is not None:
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

    def _record(self, phase: str) -> None:
        env, ctrl, obs = self.env, self.ctrl, self.obs
        k = self.ref.k
        mg = np.full(5, np.nan)
        if ctrl is not None:
            mg[self.grasp_idx] = friction_margin(self.contact, self.prior.friction)
        d = env.data
        self.log.append(
            t=obs.t, phase=PHASES.index(phase), arm_q=obs.arm_q, hand_q=obs.hand_q, hand_cmd=self.theta_cmd,
            synergy=ctrl.e_cmd if ctrl else np.zeros(k), synergy_ref=ctrl.plan.mean(ctrl.tau) if ctrl else np.zeros(k),
            synergy_ref_std=ctrl.plan.std(ctrl.tau) if ctrl else np.zeros(k), fingertip_force=obs.tactile,
            friction_margin=mg, grip_force=float(self.grip_w @ self.contact[:, 0]),
            force_target=ctrl.regulator.target_ if ctrl else 0.0, squeeze=ctrl.s if ctrl else 0.0,
            object_pos=d.xpos[env.obj_body], object_quat=d.xquat[env.obj_body],
            poured=float(obs.mechanism.get("poured_g", 0.0)))

    # ------------------------------------------------------------------ summary
    def summary_metrics(self) -> dict[str, Any]:
        mon = self.env.monitors
        out: dict[str, Any] = {"broken": mon.broken, "dropped": mon.dropped, "slip_events": mon.slip_events,
                               "peak_object_force": float(mon.breakage.peak_force)}
        if mon.held_forces:
            F = np.array(mon.held_forces)
            grip = F @ self.grip_w
            grip = grip[grip > 0.05]
            out["grip_force_peak"] = float(grip.max()) if grip.size else 0.0
            out["grip_force_mean"] = float(grip.mean()) if grip.size else 0.0
            out["grip_force_p05"] = float(np.percentile(grip, 5)) if grip.size else 0.0
            out["grip_force_p95"] = float(np.percentile(grip, 95)) if grip.size else 0.0
            out["fingertip_force_peak"] = float(F.max())
            out["thumb_force_mean"] = float(F[:, 0][F[:, 0] > 0.05].mean()) if np.any(F[:, 0] > 0.05) else 0.0
        if mon.margins:
            out["min_friction_margin"] = float(np.min(mon.margins))
        if self.current_law is not None:
            out["hand_actuation"] = "current"
            out["force_to_current"] = self.current_law.source
            if self._force_err:
                E = np.abs(np.array(self._force_err))
                out["force_error_mean"] = float(E.mean())      # N, |target - sensed| per grasping pad
                out["force_error_p95"] = float(np.percentile(E, 95))
            if self._net_vs_analytic:
                D = np.array(self._net_vs_analytic)
                out["current_network_vs_analytic_rms"] = float(np.sqrt(np.mean(D ** 2)))   # A
        return out


def _class_half_extents(kind: str) -> np.ndarray:
    from ks_cli.world.catalogue import CATALOGUE

    return np.asarray(CATALOGUE[kind].half_extents, dtype=float)
