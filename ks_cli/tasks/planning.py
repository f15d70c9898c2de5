"""The agent's planning (`GraspPlanning`, a part of `ks_cli.tasks.agent.Agent`): the arm's
inverse kinematics to a pose, the Eq. 7 mapping of the perceived object to the grasp posture and
the KMP plan through its via-points (`plan_hand`), the grasp frame and the pre-grasp / grasp arm
postures (`plan_grasp`), the hand's clearance above the table and the robot's own points in a
depth cloud (`robot_mask`).

A mixin: it reads the attributes `ks_cli.tasks.agent.Agent.__init__` sets (``env``, ``cfg``,
``hand``, ``ref``, ``style``, ``opt``, ``geom``, ``q_home``, ``q_lower``, ``q_upper``, ``obs``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ks_cli.control.grasp import RegulatorConfig
from ks_cli.control.ik import dls_step, pose_error
from ks_cli.control.mapping import FINGER_ORDER, default_fingertips, default_pad_normals, map_grasp, posture
from ks_cli.control.synergy import SynergyController, SynergyPlan, min_jerk
from ks_cli.sim.env import EpisodeFailure
from ks_cli.tasks.scene import PerceivedScene


class GraspPlanning:
    """Planning of an episode (module docstring)."""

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


def _class_half_extents(kind: str) -> np.ndarray:
    from ks_cli.world.catalogue import CATALOGUE

    return np.asarray(CATALOGUE[kind].half_extents, dtype=float)
