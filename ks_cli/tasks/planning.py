"""Planning an episode from what was perceived: the hand's synergy plan and the arm's grasp pose.

Pure functions of the perceived scene, the configs and the robot's own kinematic model; the policy
(`ks_cli.tasks.policy`) calls them once, after perceiving, and keeps what they return.

* `plan_hand`: the Eq. 7 mapping of the perceived width to the grasp e_g (`ks_cli.control.mapping`),
  the pre-grasp opening, and the KMP reference (Eq. 2) through the via-points: the opening, three
  points on the closing line, e_g and the task's manipulation end-points (`HandPlan`). For a class
  the model has no demonstrations of, the pooled reference is first adapted to the perceived object
  (`adaptation_track_for`: the learned descriptor map's landmark track, `ks_cli.learning.adaptation`).
* `plan_grasp`: the grasp frame and the arm postures of the pre-grasp and the grasp, the first of
  the ranked candidates (palm flips, tilts) that the arm reaches and that clears the table
  (`GraspPose`).
* `ik_to`: damped least-squares IK to a palm pose on the robot's model (`ks_cli.control.ik`).
* `robot_mask`: the hand's own points in a depth cloud (link capsules at the encoder readings).

The hand's kinematics come from the robot's own `ks_cli.control.hand_model.HandModel` (the
generated hand's, or one built from a robot file's compiled MJCF).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.control.ik import ik_iteration, pose_error
from ks_cli.control.mapping import FINGER_ORDER, GraspMapping, map_grasp, posture
from ks_cli.control.synergy import SynergyPlan, SynergyReference, min_jerk
from ks_cli.sim.env import EpisodeFailure
from ks_cli.tasks.perceived_scene import PerceivedScene, robot_point_mask
from ks_cli.tasks.task_config import TaskConfig

#: m: the pre-grasp opening by grasp style, the fingertips this far outside the perceived surface
#: before the close (a task config's ``[grasp] open_clearance`` replaces it)
OPEN_CLEARANCE = {"top": 0.025, "side": 0.03}

#: (tau, e) via-points of the hand, given the grasp mapping (a task's manipulation end-points).
ViaPoints = Callable[[GraspMapping], list[tuple[float, np.ndarray]]]


@dataclass(frozen=True)
class HandPlan:
    """The hand's plan: the grasp mapping (Eq. 7), the adapted KMP reference (Eq. 2), the open
    posture before the closure, the squeeze beyond which the finger servos saturate (synergy
    units), and the width the mapping used (m)."""

    mapping: GraspMapping
    reference: SynergyPlan
    e_open: np.ndarray
    s_max: float
    width: float
    adaptation: Any = None     # the `Adaptation` the pooled reference was adapted with (None: a class of its own)


@dataclass(frozen=True)
class GraspPose:
    """The arm's side of the grasp (world frame): palm rotation ``R``, the grasp and pre-grasp palm
    positions, the grasp's palm normal ``n_w``, the arm postures reaching them, the lift above the
    table the candidate needed (m), the perceived object centre and table height, the grasp centre,
    and where the object sits in the palm frame once grasped (`obj_in_palm`)."""

    R: np.ndarray
    p_grasp: np.ndarray
    p_pre: np.ndarray
    n_w: np.ndarray
    q_pre: np.ndarray
    q_grasp: np.ndarray
    raise_: float
    obj_est: np.ndarray
    table_z: float
    centre: np.ndarray
    obj_in_palm: np.ndarray


def class_width(kind: str) -> float:
    """The object class's nominal width (m): twice its middle half extent (the catalogue prior)."""
    from ks_cli.world.catalogue import CATALOGUE

    return 2.0 * float(np.sort(np.asarray(CATALOGUE[kind].half_extents, dtype=float))[1])


def biased_width(per: PerceivedScene, kind: str, bias: float) -> PerceivedScene:
    """The perceived scene with its object width off by ``bias`` (m): a sensing error of the size the
    Eq. 7 mapping sizes the grasp from (the ``size_error`` study condition). An unmeasured width
    (None: the class prior) is the prior plus the bias. ``bias = 0`` returns ``per`` itself."""
    if not bias:
        return per
    width = per.object_width if per.object_width is not None else class_width(kind)
    return replace(per, object_width=float(width) + float(bias))


def plan_hand(per: PerceivedScene, cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, style: str,
              kernel: str, via_points: ViaPoints | None = None, hand_model: Any = None) -> HandPlan:
    """Eq. 7 mapping of the perceived width and the KMP plan through the via-points (module docstring).

    A width outside 0.7-1.3 x the class's nominal one (an implausible size from one depth view) is
    replaced by the class's shape prior. ``hand_model``: the robot's `ks_cli.control.hand_model.HandModel`
    (default: the generated hand's)."""
    from ks_cli.control.hand_model import GeneratedHandModel
    from ks_cli.sim.robot import hand_torque_limit

    model = hand_model if hand_model is not None else GeneratedHandModel(hand)
    spec_w = class_width(cfg.object.kind)
    width = per.object_width
    if width is None or not (0.7 * spec_w <= width <= 1.3 * spec_w):
        width = spec_w
    mp = map_grasp(width, ref.E, ref.theta0, hand.lower, hand.upper, model.tip_positions,
                   pad_normals=model.tip_normals, fingers=cfg.grasp.fingers, e_prior=ref.e_grasp)
    # squeeze beyond which the finger servos saturate (torque limit / stiffness)
    kp = hand.servo.kp
    dtheta = np.abs(ref.E @ mp.squeeze_direction) / max(mp.aperture_rate, 1e-9)   # rad per m, per joint
    s_max = float(0.9 * np.min(hand_torque_limit(hand) / kp / np.maximum(dtheta, 1e-9)))
    # the pre-grasp opening: the fingertips this far outside the perceived surface ([grasp]
    # open_clearance, else the grasp style's default)
    clearance = cfg.grasp.open_clearance if cfg.grasp.open_clearance is not None else OPEN_CLEARANCE[style]
    e_open = mp.squeeze(-clearance)
    # the closure runs along the grasp's closing direction de: via-points on the line from the
    # pre-grasp opening to e_g (min-jerk spaced), so that the fingers reach the surface together
    # wherever the demonstration's closure went in between
    closure = [(ref.tau_pre + u * (ref.tau_grasp - ref.tau_pre), e_open + min_jerk(u) * (mp.e_grasp - e_open))
               for u in (0.25, 0.5, 0.75)]
    pts = [(ref.tau_pre, e_open), *closure, (ref.tau_grasp, mp.e_grasp)] + list(via_points(mp) if via_points else [])
    pts.sort(key=lambda p: p[0])
    a = adaptation_track_for(cfg, hand, ref, mp, width)
    reference = SynergyPlan(ref, np.array([p[0] for p in pts]), np.vstack([p[1] for p in pts]), kernel=kernel,
                            track=None if a is None else (a.t, a.mu, a.sigma))
    return HandPlan(mapping=mp, reference=reference, e_open=e_open, s_max=s_max, width=float(width), adaptation=a)


def adaptation_track_for(cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, mp: GraspMapping,
                         width: float) -> Any:
    """The adaptation of the pooled reference to the perceived object (None for a class of its own).

    The descriptor is the class's shape and its catalogue extents scaled to the perceived width;
    the learned map gives the landmark values (`ks_cli.learning.adaptation.adapt`, an
    `ExtrapolationWarning` when the object is outside the model's objects), except the grasp and
    the hold, which are the plan's own Eq. 7 grasp e_g (the tactile law squeezes from it). The
    closure between the pre-grasp and the grasp is the plan's Eq. 7 line: the track keeps out of it."""
    if ref.descriptor_map is None or ref.prior is None:
        return None
    from ks_cli.control.adaptation import eq7_landmarks, hand_has_kinematics
    from ks_cli.learning.adaptation import adapt, adaptation_track
    from ks_cli.learning.descriptors import ObjectDescriptor
    from ks_cli.world.catalogue import CATALOGUE

    spec = CATALOGUE[cfg.object.kind]
    ext = np.sort(2.0 * np.asarray(spec.half_extents, dtype=float))
    desc = ObjectDescriptor(cfg.object.kind, spec.shape, ext * (width / ext[1]))
    dmap, prior = ref.descriptor_map, ref.prior
    mean = eq7_landmarks(hand)(desc, prior) if any(kd.startswith("eq7") for kd in dmap.kind_) \
        and hand_has_kinematics(hand) else None
    a = adapt(desc, prior, dmap, mean=mean)
    values = np.array(a.values, dtype=float)
    for j, name in enumerate(prior.landmarks.names):
        if name in ("grasp", "hold_end"):
            values[j] = mp.e_grasp
    t = adaptation_track(prior, values, std=a.std, map_kinds=a.map_kinds)
    keep = (t.t < ref.tau_pre - 0.02) | (t.t > ref.tau_grasp + 0.02)
    t.t, t.mu, t.sigma = t.t[keep], t.mu[keep], t.sigma[keep]
    t.kind = tuple(kd for kd, k in zip(t.kind, keep) if k)
    t.extrapolation = a.extrapolation
    return t


def ik_to(palm_fk: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]], p: np.ndarray, R: np.ndarray,
          q0: np.ndarray, lower: np.ndarray, upper: np.ndarray, q_rest: np.ndarray, iters: int = 300) -> np.ndarray:
    """Arm posture (7,) that puts the palm at ``(p, R)``, by damped least squares from ``q0``;
    `EpisodeFailure` ``unreachable`` when it stays more than 1 cm / 0.05 rad away."""
    q = np.array(q0, dtype=float)
    p_t, R_t = np.asarray(p, dtype=float), np.asarray(R, dtype=float)
    lo, hi, rest = (np.asarray(a, dtype=float) for a in (lower, upper, q_rest))
    for _ in range(iters):
        pc, Rc, J = palm_fk(q)
        q_next, err = ik_iteration(pc, Rc, J, p_t, R_t, q, lo, hi, rest, 0.05, 0.2, 0.05, 0.05, 0.1)
        if err < 1e-5:
            break
        q = q_next
    pc, Rc, _ = palm_fk(q)
    e = pose_error(pc, Rc, p, R)
    if np.linalg.norm(e[:3]) > 0.01 or np.linalg.norm(e[3:]) > 0.05:
        raise EpisodeFailure("unreachable", f"arm cannot reach the pose at {np.round(p, 3).tolist()} (IK error "
                             f"{np.linalg.norm(e[:3]) * 1000:.0f} mm)")
    return q


def table_clearance(hand: HandConfig, model: Any, ref: SynergyReference, mapping: GraspMapping, obj: np.ndarray,
                    R: np.ndarray, postures: list[np.ndarray], table_z: float) -> float:
    """Smallest height (m) of any hand link capsule (``model.link_segments``) above the perceived
    table, hand at the grasp."""
    low = np.inf
    for e in postures:
        th = posture(e, ref.E, ref.theta0, hand.lower, hand.upper)
        for pts, radius in model.link_segments(th):
            z = (pts - mapping.center_palm) @ R.T[:, 2] + obj[2] - radius
            low = min(low, float(z.min()))
    return low - table_z


def plan_grasp(per: PerceivedScene, cfg: TaskConfig, hand: HandConfig, model: Any, ref: SynergyReference,
               hp: HandPlan, style: str, palm_fk: Callable, q_home: np.ndarray, lower: np.ndarray,
               upper: np.ndarray, reach_check: Callable[[GraspPose], None] | None = None) -> GraspPose:
    """Grasp frame and arm postures of the pre-grasp and grasp (the first reachable candidate).

    Candidates: the palm's opposition axis either way (and, for a side grasp, the palm normal
    either way), each untilted and tilted by +-15 / +-30 degrees about two axes, ranked by the lift
    needed to clear the table, the tilt and the turn from the home posture; the best eight are
    tried. ``reach_check(pose)`` may refuse a candidate (an `EpisodeFailure`): the task's own test."""
    from ks_cli.control.grasp_frame import grasp_axes, grasp_rotation
    from ks_cli.transforms import matrix_from_axis_angle

    mp = hp.mapping
    tips = mp.fingertips
    others = [FINGER_ORDER.index(f) for f in cfg.grasp.fingers if f != "thumb"]
    u_p = tips[others].mean(axis=0) - tips[0]
    n_p = np.array([0.0, 0.0, 1.0])
    obj = np.asarray(per.object_pos, dtype=float).copy()
    obj_est = obj.copy()
    table_z = float(per.table_z)
    obj[2] += cfg.grasp.grasp_height
    u_w0, n_w0 = grasp_axes(style, obj, per.long_axis)
    _, R_home, _ = palm_fk(q_home)
    postures = [hp.e_open, mp.e_grasp, mp.squeeze(0.01)]
    cands = []
    for su in (1.0, -1.0):
        for sn in ((1.0, -1.0) if style == "side" else (1.0,)):
            R0 = grasp_rotation(u_p, n_p, su * u_w0, sn * n_w0)
            w_ax = np.cross(np.array([0.0, 0.0, 1.0]), su * u_w0)
            tilts = [(None, 0.0)] + [(ax, a) for ax in (su * u_w0, w_ax) for a in np.deg2rad([-15, 15, -30, 30])]
            for ax, a in tilts:
                R = R0 if ax is None else matrix_from_axis_angle(ax, a) @ R0
                clear = table_clearance(hand, model, ref, mp, obj, R, postures, table_z)
                raise_ = max(0.0, cfg.grasp.table_clearance - clear)
                ang = float(np.arccos(np.clip((np.trace(R_home.T @ R) - 1) / 2, -1, 1)))
                cost = raise_ / 0.003 + abs(a) / np.deg2rad(30) + 0.1 * ang
                cands.append((cost, R, sn * n_w0, raise_))
    cands.sort(key=lambda c: c[0])
    last: EpisodeFailure | None = None
    for _, R, n_w, raise_ in cands[:8]:
        g = obj + np.array([0.0, 0.0, raise_])
        p_grasp = g - R @ mp.center_palm
        p_pre = p_grasp + np.array([0.0, 0.0, 1.0]) * cfg.motion.approach_height
        try:
            q_pre = ik_to(palm_fk, p_pre, R, q_home, lower, upper, q_home)
            q_grasp = ik_to(palm_fk, p_grasp, R, q_pre, lower, upper, q_home)
            pose = GraspPose(R=R, p_grasp=p_grasp, p_pre=p_pre, n_w=n_w, q_pre=q_pre, q_grasp=q_grasp, raise_=raise_,
                             obj_est=obj_est, table_z=table_z, centre=obj, obj_in_palm=R.T @ (obj_est - p_grasp))
            if reach_check is not None:
                reach_check(pose)
            return pose
        except EpisodeFailure as exc:
            last = exc
    assert last is not None
    raise last


def robot_mask(points: np.ndarray, hand: HandConfig, model: Any, hand_q: np.ndarray, palm_pos: np.ndarray,
               palm_rot: np.ndarray) -> np.ndarray:
    """Points (N, 3) of the hand itself: link capsules (``model.link_segments``) at the encoder
    readings and the palm box (`robot_point_mask`)."""
    parts = model.link_segments(np.clip(hand_q, hand.lower, hand.upper))
    segs, radii = [p for p, _ in parts], [r for _, r in parts]
    return robot_point_mask(points, palm_pos, palm_rot, np.array(segs), np.array(radii),
                            palm_half_size=np.asarray(model.palm_half_size, dtype=float))
