"""One control step of the policy: a target and an observation in, a `Command` out.

`ControlStep.command(target, obs)` runs, every 2 ms control period:

1. the arm: one damped least-squares IK step of the commanded posture towards the target palm
   pose (`ks_cli.control.ik.tracking_step`; the arm's position servos track the commanded joints),
   skipped while the target stays put and the last step had converged;
2. the hand: the sensed fingertip forces in estimated contact frames, the wrench the held object
   needs (Eq. 11's ``pinv(G) w``, from the class's nominal mass and the commanded acceleration),
   and the synergy hand law (`ks_cli.control.synergy.SynergyController`: the Eq. 7 posture of the
   KMP reference plus the regulated squeeze);
3. the motors of a current-driven hand (`ks_cli.control.current_law.CurrentLaw`): the force loop's
   currents on the grasping fingers once touch regulates, the position loop's elsewhere.

Everything it uses is sensed (the observation) or its own (the commanded posture, the estimates).
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.control.grasp import friction_margin, grip_weights
from ks_cli.control.ik import largest_change, same_pose, tracking_step
from ks_cli.control.mapping import FINGER_ORDER
from ks_cli.control.sensed_contact import sensed_contact_forces, sensed_load, wrench_need
from ks_cli.control.synergy import ObjectPrior, SynergyController, SynergyReference
from ks_cli.sim.env import Command, EpisodeFailure, Observation
from ks_cli.tasks.plan import PHASES
from ks_cli.tasks.task_config import TaskConfig
from ks_cli.transforms import frame_point

IK_SETTLED = 1e-6   # rad: a DLS step that moves no joint by more than this has converged


class Target(NamedTuple):
    """What a segment asks of one control step: the phase, the palm pose (world), the synergy
    reference's normalised time (None: unchanged), whether the object must be held, the commanded
    Cartesian acceleration (m/s^2, for the wrench need) and whether to capture a depth frame
    (immutable; a tuple, built every step at a fifth of a frozen dataclass's cost)."""

    phase: str
    p: np.ndarray
    R: np.ndarray
    tau: float | None
    held: bool
    accel: np.ndarray | None = None
    capture: bool = False


class ControlStep:
    """The per-step control law and its state (module docstring)."""

    def __init__(self, cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, options: Any, palm_fk: Any,
                 dt: float, q_home: np.ndarray, hand0: np.ndarray, *, hand_model: Any = None,
                 q_limits: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        from ks_cli.control.arm_kinematics import PANDA_LOWER, PANDA_UPPER
        from ks_cli.control.hand_model import GeneratedHandModel, grasp_actuators

        self.cfg, self.hand, self.ref, self.opt, self.palm_fk, self.dt = cfg, hand, ref, options, palm_fk, dt
        # the robot's own model of its hand (`ks_cli.control.hand_model`; default: the generated hand's)
        self.hand_model = hand_model if hand_model is not None else GeneratedHandModel(hand)
        self.grasp_idx = np.array([FINGER_ORDER.index(f) for f in cfg.grasp.fingers])
        self.grip_w = grip_weights(cfg.grasp.fingers)
        self.grasp_joints = grasp_actuators(self.hand_model, self.grasp_idx)
        self.prior = ObjectPrior(mass=cfg.object.mass, friction=cfg.object.friction, force_limit=cfg.object.force_limit)
        self.q_home = q_home
        self.q_lower, self.q_upper = q_limits if q_limits is not None else (PANDA_LOWER, PANDA_UPPER)
        self.q_cmd = q_home.copy()
        self.theta_cmd = hand0.copy()
        self.current_cmd = np.zeros(hand.n_joints)
        self.contact = np.zeros((len(self.grasp_idx), 3))
        self.ctrl: SynergyController | None = None
        self.obj_est: np.ndarray | None = None
        self.obj_in_palm: np.ndarray | None = None
        self.phase = "perceive"
        self.time = 0.0
        self._f_wrench = 0.0
        self._steps = 0
        self._ik_last: tuple[np.ndarray, np.ndarray, bool] | None = None   # (target p, R, settled) of the last IK step
        self._contact_posture: tuple[np.ndarray, np.ndarray] | None = None   # (encoders, reference) at force onset
        self._grip_at_release = 0.0
        self._s_onset: float | None = None   # the squeeze when the force loop took over after a guarded close
        self.slip_detections: list[tuple[float, int]] = []   # (s, pad) of the slip-aware regulator's detections
        self._force_err: list[np.ndarray] = []
        self._net_vs_analytic: list[np.ndarray] = []
        self.current_law: Any = None
        if options.actuation == "current":
            from ks_cli.control.current_law import CurrentLaw
            from ks_cli.control.motor import motor_params

            self.current_law = CurrentLaw(hand, motor_params(hand), self.grasp_idx, kp=hand.servo.kp,
                                          kv=hand.servo.kv, network=options.motor_network, grip_weights=self.grip_w,
                                          hand_model=self.hand_model)

    # ------------------------------------------------------------------ plan and state changes
    def plan(self, hp: Any, per: Any) -> None:
        """The hand law of the planned grasp (`ks_cli.tasks.planning.HandPlan`) and the perceived
        object centre (the estimate until the grasp)."""
        from ks_cli.control.grasp import RegulatorConfig
        from ks_cli.control.slip import SlipConfig

        g, sl = self.cfg.grasp, self.cfg.slip
        if g.regulation == "slip":
            reg: Any = SlipConfig(force_limit=self.prior.force_limit, floor=sl.floor, margin_target=g.margin_target,
                                  safety=g.safety, gain=g.gain, max_rate=sl.max_rate, detect_margin=sl.detect_margin,
                                  rate_threshold=sl.rate_threshold, rate_tau=sl.rate_tau, boost=sl.boost,
                                  hold=sl.hold, relax_time=sl.relax_time, ratio_tau=sl.ratio_tau,
                                  load_tau=sl.load_tau)
        else:
            reg = RegulatorConfig(force_min=g.force_min, force_max=g.force_max, force_limit=self.prior.force_limit,
                                  safety=g.safety, margin_target=g.margin_target, gain=g.gain, max_rate=0.05)
        self.ctrl = SynergyController(self.ref, hp.mapping, hp.reference, self.hand.lower, self.hand.upper, reg,
                                      self.prior, s_max=hp.s_max, grip_weights=self.grip_w, e_open=hp.e_open,
                                      dt=self.dt)
        self.obj_est = np.asarray(per.object_pos, dtype=float).copy()

    def grasped(self, obj_in_palm: np.ndarray) -> None:
        """From now on the object's centre is carried by the palm at ``obj_in_palm`` (palm frame)."""
        self.obj_in_palm = np.ascontiguousarray(obj_in_palm, dtype=float)

    def object_centre(self, obs: Observation) -> np.ndarray:
        """The perceived centre until the grasp, then the grasp centre carried by the palm (FK)."""
        if self.obj_in_palm is None:
            return self.obj_est
        return frame_point(obs.palm_pos, obs.palm_rot, self.obj_in_palm)

    def sensed_contacts(self, obs: Observation, centre: np.ndarray | None = None) -> np.ndarray:
        """The grasping pads' readings in estimated contact frames ``[F_n, |F_t|, 0]`` (n, 3)
        (``centre``: `object_centre` of ``obs`` when the caller has it)."""
        c = self.object_centre(obs) if centre is None else centre
        out = np.empty((self.grasp_idx.shape[0], 3))
        sensed_contact_forces(obs.tactile, obs.pad_rot, obs.pad_pos, self.grasp_idx, c, out)
        return out

    # ------------------------------------------------------------------ one step
    def command(self, tg: Any, obs: Observation) -> Command:
        t_c = time.perf_counter()
        ctrl = self.ctrl
        self.phase = tg.phase
        p_t, R_t = tg.p, tg.R
        last = self._ik_last
        # the arm holds its joint targets while its target pose stays put and the last DLS step had
        # converged (moved no joint by more than IK_SETTLED rad): the step would only creep along
        # the null space; any new target pose runs the step again
        if not (last is not None and last[2] and same_pose(last[0], last[1], p_t, R_t)):
            pc, Rc, J = self.palm_fk(self.q_cmd)
            q_new = np.empty(self.q_cmd.shape[0])
            ep_n, er_n = tracking_step(pc, Rc, J, p_t, R_t, self.q_cmd, self.q_lower, self.q_upper, self.q_home,
                                       0.02, 0.1, 0.02, 0.05, 0.004, q_new)
            if ep_n > 0.03 or er_n > 0.3:
                raise EpisodeFailure("unreachable", f"arm cannot follow the '{tg.phase}' motion (tracking error "
                                     f"{ep_n * 1000:.0f} mm, {np.degrees(er_n):.0f} deg)")
            settled = largest_change(q_new, self.q_cmd) < IK_SETTLED
            self.q_cmd = q_new
            self._ik_last = (p_t.copy(), R_t.copy(), settled)
        theta = self.theta_cmd
        held = tg.held
        if ctrl is not None:
            centre = self.object_centre(obs)
            self.contact = self.sensed_contacts(obs, centre)
            follows_load = ctrl.loads_at_grip
            loading = held and ctrl.mode in ("hold", "pour") or ctrl.mode == "grip" and follows_load
            if loading and self._steps % 5 == 0:   # with the controller's friction estimate (the prior at first)
                prior = ObjectPrior(self.prior.mass, ctrl.regulator.mu, self.prior.force_limit)
                self._f_wrench = wrench_need(obs.pad_pos[self.grasp_idx], centre, prior, tg.accel,
                                             self.cfg.grasp.margin_target)
            detections = getattr(ctrl.regulator, "detections_", ())
            n_det = len(detections)
            load = sensed_load(obs.tactile, obs.pad_rot, self.grasp_idx) if follows_load else 0.0   # world (3,)
            theta = ctrl.update(self.contact, tau=tg.tau, tactile=self.opt.tactile,
                                wrench_need=self._f_wrench if loading else 0.0, load=load,
                                readings=obs.tactile[self.grasp_idx] if follows_load else None)
            if len(detections) > n_det:   # a slip detected: its time and finger
                self.slip_detections.append((obs.t, int(self.grasp_idx[detections[-1][1]])))
            self.theta_cmd = theta
        current = None
        if self.current_law is not None:
            current = self._currents(theta, obs)
            self.current_cmd = current
        self._steps += 1
        self.time += time.perf_counter() - t_c
        return Command(self.q_cmd, theta, current, phase=tg.phase, capture=tg.capture)   # arrays never written in place

    def _currents(self, theta: np.ndarray, obs: Observation) -> np.ndarray:
        law, ctrl = self.current_law, self.ctrl
        force = ctrl is not None and self.opt.tactile and ctrl.mode in ("grip", "hold", "pour")
        # the release hands the fingers from the force loop to the position loop gradually: the
        # commanded grip fades out over the release while the soft loop opens the hand (a switch at
        # once would squeeze the object harder for ~50 ms: 0.8 -> 1.4 N on a grape)
        releasing = ctrl is not None and ctrl.mode == "release" and self._contact_posture is not None
        if force or releasing:
            if force:
                self._grip_at_release = ctrl.regulator.target_
            target = ctrl.regulator.target_ if force else self._grip_at_release * (1.0 - ctrl.release_u)
            f_des = law.desired_forces(target, self.grip_w, self.contact[:, 0])
            # the reference posture on the surface, no squeeze; after a guarded close (the fingers stopped
            # at the sensed surface, [grasp] contact_force) it follows the regulator's squeeze since the
            # force loop took over, so that the soft position loop does not hold the fingers where they
            # first touched: an object that rolls or relaxes in the pinch is followed, not let go
            s_ref = ctrl.s if self._s_onset is None else self._s_onset
            surface = ctrl.squeezed_posture(ctrl.e_cmd, -s_ref)[1]
            # the soft position loop holds the posture the encoders read when the force loop took
            # over (plus the reference's later changes, e.g. the manipulation via-point), not the
            # planned surface posture: a perceived size off by a millimetre would otherwise hide a
            # squeeze in the impedance that the force loop cannot take back
            if self._contact_posture is None:
                self._contact_posture = (obs.hand_q.copy(), surface.copy())
                if self.cfg.grasp.contact_force > 0:
                    self._s_onset = float(ctrl.s)
            surface = self._contact_posture[0] + (surface - self._contact_posture[1])
            current = law.force(f_des, self.contact[:, 0], surface, obs.hand_q, obs.hand_qdot, self.dt)
            if force:
                self._force_err.append(law.force_error_)   # a new array every force step
            if law.network is not None and law.checked_:
                self._net_vs_analytic.append(law.network_[law.force_joints] - law.analytic_[law.force_joints])
            return current
        self._contact_posture = None
        self._s_onset = None
        return law.position(theta, obs.hand_q, obs.hand_qdot)

    # ------------------------------------------------------------------ what it reports
    def telemetry(self) -> dict[str, Any]:
        """The last step's commanded and estimated quantities (the episode log's part of a sample)."""
        ctrl, k = self.ctrl, self.ref.k
        mg = np.full(5, np.nan)
        if ctrl is not None:
            mg[self.grasp_idx] = friction_margin(self.contact, self.prior.friction)
        return {"phase": PHASES.index(self.phase), "hand_cmd": self.theta_cmd,
                "synergy": ctrl.e_cmd if ctrl else np.zeros(k),
                "synergy_ref": ctrl.plan.mean(ctrl.tau) if ctrl else np.zeros(k),
                "synergy_ref_std": ctrl.plan.std(ctrl.tau) if ctrl else np.zeros(k), "friction_margin": mg,
                "grip_force": float(self.grip_w @ self.contact[:, 0]),
                "force_target": ctrl.regulator.target_ if ctrl else 0.0, "squeeze": ctrl.s if ctrl else 0.0}

    def motor_metrics(self) -> dict[str, Any]:
        """The current-driven hand's metrics: the force loop's error and the network against the analytic currents."""
        law = self.current_law
        if law is None:
            return {}
        out: dict[str, Any] = {"hand_actuation": "current", "force_to_current": law.source}
        if self._force_err:
            E = np.abs(np.array(self._force_err))
            out["force_error_mean"] = float(E.mean())      # N, |target - sensed| per grasping pad
            out["force_error_p95"] = float(np.percentile(E, 95))
        if self._net_vs_analytic:
            D = np.array(self._net_vs_analytic)
            out["current_network_vs_analytic_rms"] = float(np.sqrt(np.mean(D ** 2)))   # A
        return out
