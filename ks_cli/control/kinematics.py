"""Kinematics of the simulated robot: the Franka Emika Panda arm and the Inspire-style hand.

Pure numpy (no MuJoCo): the same numbers generate the MJCF model (`ks_cli.sim.robot`), so the
simulation and these functions agree to rounding (tested to < 1e-6 m).

Arm
---
The Panda's published kinematics use Craig's *modified* Denavit-Hartenberg convention
(Franka Control Interface documentation): the transform from frame ``i-1`` to frame ``i`` is::

    T_i = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)

with the rows of `PANDA_DH` ``(a, d, alpha)`` and a fixed flange transform ``TransZ(0.107)``.
At ``q = 0`` the flange sits at ``(0.088, 0, 0.926)`` m in the base frame, pointing down.

Hand
----
Palm frame: origin at the palm box centre, ``x`` across the palm towards the thumb side, ``y``
along the fingers, ``z`` the palm normal (the fingers close towards ``+z``). Each of index,
middle, ring and little has a proximal joint (the actuated angle ``theta``) and a distal joint
coupled as ``distal = coupling * proximal`` (``hand.toml`` ``coupling``); the thumb has a
rotation joint about the palm's ``-y`` axis (swinging it from lateral ``+x`` to the palm normal
``+z``) and a flexion joint with its own coupled distal joint (``[thumb_sim]``). Each phalanx
frame has ``y`` along the phalanx, ``x`` the flexion axis and ``z`` the palmar side; the
fingertip pad (the tactile sensor) sits on the palmar side of the distal phalanx, and the
*pad point* returned by `fingertip_positions` is the centre of the pad's outer (contact) face.
Finger order everywhere: thumb, index, middle, ring, little (`FINGERS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.errors import KsError

# --------------------------------------------------------------------------------------- arm
#: Modified DH parameters of the Panda, one row per joint: ``a`` (m), ``d`` (m), ``alpha`` (rad).
PANDA_DH = np.array([
    [0.0, 0.333, 0.0],
    [0.0, 0.0, -np.pi / 2],
    [0.0, 0.316, np.pi / 2],
    [0.0825, 0.0, np.pi / 2],
    [-0.0825, 0.384, -np.pi / 2],
    [0.0, 0.0, np.pi / 2],
    [0.088, 0.0, np.pi / 2],
])
#: Flange offset along joint 7's axis (m).
PANDA_FLANGE_D = 0.107
#: Joint limits (rad), Franka datasheet.
PANDA_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PANDA_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
#: Joint torque limits (N m), Franka datasheet.
PANDA_TORQUE_LIMIT = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Joint velocity limits (rad/s), Franka datasheet.
PANDA_VELOCITY_LIMIT = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
#: Franka's "ready" posture (flange pointing down in front of the robot).
PANDA_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
#: Link masses (kg) of links 1..7 (from Franka's published dynamic identification, rounded).
PANDA_LINK_MASSES = np.array([4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74])

FINGERS = ("thumb", "index", "middle", "ring", "little")


def mdh_transform(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """Modified-DH transform ``RotX(alpha) TransX(a) RotZ(theta) TransZ(d)``, shape (4, 4)."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    ct, st = np.cos(theta), np.sin(theta)
    return np.array([
        [ct, -st, 0.0, a],
        [st * ca, ct * ca, -sa, -d * sa],
        [st * sa, ct * sa, ca, d * ca],
        [0.0, 0.0, 0.0, 1.0],
    ])


def _check_q(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (7,):
        raise ValueError(f"expected 7 arm joint angles, got shape {q.shape}")
    return q


def panda_fk(q: np.ndarray, *, all_frames: bool = False) -> np.ndarray:
    """Flange pose of the Panda in its base frame.

    Parameters
    ----------
    q : array, shape (7,)
        Joint angles (rad).
    all_frames : bool
        Return every frame: joint frames 1..7 then the flange.

    Returns
    -------
    T : array, shape (4, 4), or (8, 4, 4) with ``all_frames``
    """
    q = _check_q(q)
    T = np.eye(4)
    frames = []
    for (a, d, alpha), qi in zip(PANDA_DH, q):
        T = T @ mdh_transform(a, d, alpha, qi)
        frames.append(T)
    flange = T @ mdh_transform(0.0, PANDA_FLANGE_D, 0.0, 0.0)
    frames.append(flange)
    return np.array(frames) if all_frames else flange


def panda_jacobian(q: np.ndarray, tool: np.ndarray | None = None) -> np.ndarray:
    """Geometric Jacobian of the flange (or of a tool point) in the base frame.

    Parameters
    ----------
    q : array, shape (7,)
    tool : array, shape (3,), optional
        Point in the flange frame whose velocity is wanted (default the flange origin).

    Returns
    -------
    J : array, shape (6, 7)
        Rows 0-2 linear velocity (m/s per rad/s), rows 3-5 angular velocity, both in the base
        frame: ``[v; w] = J qdot``.
    """
    frames = panda_fk(q, all_frames=True)
    p = frames[-1][:3, 3].copy()
    if tool is not None:
        p = p + frames[-1][:3, :3] @ np.asarray(tool, dtype=float)
    J = np.zeros((6, 7))
    for i in range(7):
        z = frames[i][:3, 2]
        o = frames[i][:3, 3]
        J[:3, i] = np.cross(z, p - o)
        J[3:, i] = z
    return J


# -------------------------------------------------------------------------------------- hand
@dataclass(frozen=True)
class Link:
    """One rigid phalanx (or palm-fixed segment) of a finger chain.

    ``pos`` (3,) and ``rot`` (3, 3) place the link's frame in its parent's frame (at zero joint
    angle); the hinge ``joint`` turns about ``axis`` (3,) (link frame) by ``coeff * theta[actuator]``.
    ``capsule`` (2, 3) is the segment the link's capsule geom spans (link frame).
    """

    name: str
    joint: str
    pos: np.ndarray
    rot: np.ndarray
    axis: np.ndarray
    actuator: int
    coeff: float
    lower: float
    upper: float
    capsule: np.ndarray
    radius: float
    mass: float


@dataclass(frozen=True)
class HandGeometry:
    """Every number of the simulated hand, derived from a `HandConfig`.

    ``chains[f]`` is the list of `Link` of finger ``FINGERS[f]`` from the palm outwards;
    ``pad_pos[f]`` is the centre of the pad box in the last link's frame and ``pad_point[f]``
    the centre of the pad's contact face (the tactile point) in that frame.
    """

    palm_half_size: np.ndarray
    palm_mass: float
    chains: tuple[tuple[Link, ...], ...]
    pad_pos: np.ndarray
    pad_point: np.ndarray
    pad_half_size: np.ndarray
    pad_shape: str
    pad_friction: np.ndarray
    pad_solref: np.ndarray
    palm_in_flange: np.ndarray
    adapter_length: float
    adapter_mass: float
    joint_index: dict[str, int]
    link_consts: tuple = field(default=(), repr=False, compare=False)

    def __post_init__(self) -> None:
        # every link of all chains (finger order), stacked: rot, rot @ K, rot @ K^2 (Rodrigues:
        # R(a) = rot (I + sin a K + (1 - cos a) K^2)), the offset, actuator, coupling, finger and
        # axis; and the links by depth with their parents (the chains walked level by level)
        links = [(f, j, link) for f, chain in enumerate(self.chains) for j, link in enumerate(chain)]
        rot, rk, rk2 = [], [], []
        for _, _, link in links:
            u = link.axis / np.linalg.norm(link.axis)
            K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
            rot.append(link.rot)
            rk.append(link.rot @ K)
            rk2.append(link.rot @ K @ K)
        start = np.cumsum([0] + [len(c) for c in self.chains])
        levels = []
        for depth in range(max(len(c) for c in self.chains)):
            idx = [int(start[f]) + depth for f, c in enumerate(self.chains) if len(c) > depth]
            levels.append((np.array(idx, dtype=int), np.array(idx, dtype=int) - 1))
        consts = _LinkConsts(
            rot=np.array(rot), rk=np.array(rk), rk2=np.array(rk2),
            pos=np.array([link.pos for _, _, link in links], dtype=float),
            actuator=np.array([link.actuator for _, _, link in links], dtype=int),
            coeff=np.array([link.coeff for _, _, link in links], dtype=float),
            finger=np.array([f for f, _, _ in links], dtype=int),
            axis=np.array([link.axis for _, _, link in links], dtype=float),
            levels=tuple(levels), last=start[1:] - 1)
        object.__setattr__(self, "link_consts", consts)


@dataclass(frozen=True)
class _LinkConsts:
    """The constants of `_link_frames` and `_tip_jacobian`, stacked over the L links (finger order)."""

    rot: np.ndarray
    rk: np.ndarray
    rk2: np.ndarray
    pos: np.ndarray
    actuator: np.ndarray
    coeff: np.ndarray
    finger: np.ndarray
    axis: np.ndarray
    levels: tuple
    last: np.ndarray


def _num(table: dict, key: str, default: float | list | None, where: str, source: str) -> np.ndarray:
    if key not in table:
        if default is None:
            raise KsError(f"hand config lacks [{where}] {key}", source)
        return np.asarray(default, dtype=float)
    try:
        val = np.asarray(table[key], dtype=float)
    except (TypeError, ValueError):
        raise KsError(f"hand config [{where}] {key} is not numeric", source) from None
    if not np.all(np.isfinite(val)):
        raise KsError(f"hand config [{where}] {key} is not finite", source)
    return val


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


_GEOMETRY_CACHE: dict[int, tuple[HandConfig, HandGeometry]] = {}


def hand_geometry(hand: HandConfig) -> HandGeometry:
    """Derive the simulated hand's links, pads and mount from ``hand.toml`` (see module doc).

    The result is cached per `HandConfig` object (configs are frozen). Raises `KsError` naming
    the file when a needed table or value is missing or invalid.
    """
    hit = _GEOMETRY_CACHE.get(id(hand))
    if hit is not None and hit[0] is hand:
        return hit[1]
    geom = _hand_geometry(hand)
    if len(_GEOMETRY_CACHE) > 64:
        _GEOMETRY_CACHE.clear()
    _GEOMETRY_CACHE[id(hand)] = (hand, geom)
    return geom


def _hand_geometry(hand: HandConfig) -> HandGeometry:
    raw, src = hand.raw, hand.source
    needed = ("thumb_rotation", "thumb_flexion", "index", "middle", "ring", "little")
    missing = [j for j in needed if j not in hand.joints]
    if missing:
        raise KsError(f"the simulated hand needs the joints {list(needed)}; missing {missing}", src)
    jidx = {j: hand.joints.index(j) for j in needed}
    for t in ("palm", "fingers", "thumb"):
        if not isinstance(raw.get(t), dict):
            raise KsError(f"hand config lacks the table [{t}]", src)
    palm, fingers, thumb = raw["palm"], raw["fingers"], raw["thumb"]
    tsim, mount, pads = raw.get("thumb_sim", {}), raw.get("mount", {}), raw.get("pads", {})

    half = _num(palm, "half_size", None, "palm", src)
    palm_mass = float(_num(palm, "mass", None, "palm", src))
    names = list(fingers.get("names", ["index", "middle", "ring", "little"]))
    if names != ["index", "middle", "ring", "little"]:
        raise KsError("hand config [fingers] names must be index, middle, ring, little", src)
    base_x = _num(fingers, "base_x", None, "fingers", src)
    lp = _num(fingers, "proximal_length", None, "fingers", src)
    ld = _num(fingers, "distal_length", None, "fingers", src)
    r_f = float(_num(fingers, "radius", None, "fingers", src))
    m_f = float(_num(fingers, "phalanx_mass", None, "fingers", src))
    for key, arr in (("base_x", base_x), ("proximal_length", lp), ("distal_length", ld)):
        if arr.shape != (4,):
            raise KsError(f"hand config [fingers] {key} needs 4 values", src)
    t_base = _num(thumb, "base", None, "thumb", src)
    t_lm = float(_num(thumb, "metacarpal_length", None, "thumb", src))
    t_lp = float(_num(thumb, "proximal_length", None, "thumb", src))
    t_ld = float(_num(thumb, "distal_length", None, "thumb", src))
    r_t = float(_num(thumb, "radius", None, "thumb", src))
    m_t = float(_num(thumb, "phalanx_mass", None, "thumb", src))
    r0 = float(_num(tsim, "rotation_offset", 0.8, "thumb_sim", src))
    c_t = float(_num(tsim, "distal_coupling", 1.0, "thumb_sim", src))
    pad_half = _num(pads, "half_size", [0.0065, 0.009, 0.0025], "pads", src)
    pad_fric = _num(pads, "friction", [0.3, 0.003, 0.0001], "pads", src)
    pad_solref = _num(pads, "solref", [0.004, 1.0], "pads", src)
    adapter = float(_num(mount, "adapter_length", 0.02, "mount", src))
    adapter_mass = float(_num(mount, "adapter_mass", 0.1, "mount", src))
    roll = float(_num(mount, "roll", 0.0, "mount", src))
    positive = [half.min(), palm_mass, lp.min(), ld.min(), r_f, m_f, t_lm, t_lp, t_ld, r_t, m_t,
                pad_half.min(), adapter_mass]
    if min(positive) <= 0 or adapter < 0 or half.shape != (3,) or pad_half.shape != (3,):
        raise KsError("hand config has a non-positive size or mass (palm, fingers, thumb, pads)", src)
    if pad_solref.shape != (2,) or pad_solref[0] < 0.002:
        raise KsError("hand config [pads] solref must be [timeconst >= 0.002 s, dampratio]", src)
    if pad_fric.shape != (3,) or pad_fric.min() < 0 or pad_fric[0] <= 0:
        raise KsError("hand config [pads] friction must be 3 values with sliding friction > 0", src)
    c = hand.coupling
    lo, up = hand.lower, hand.upper

    eye = np.eye(3)
    x_axis = np.array([1.0, 0.0, 0.0])
    chains = []
    # thumb: rotation link (palm-aligned frame at the thumb base) -> proximal -> distal
    d0 = np.array([np.cos(r0), 0.0, np.sin(r0)])
    R0 = np.column_stack([[-np.sin(r0), 0.0, np.cos(r0)], d0, [0.0, 1.0, 0.0]])
    ir, iflex = jidx["thumb_rotation"], jidx["thumb_flexion"]
    chains.append((
        Link("thumb_metacarpal", "thumb_rotation_joint", t_base, eye, np.array([0.0, -1.0, 0.0]), ir, 1.0,
             lo[ir], up[ir], np.array([[0, 0, 0], t_lm * d0]), r_t, m_t),
        Link("thumb_proximal", "thumb_flexion_joint", t_lm * d0, R0, x_axis, iflex, 1.0, lo[iflex], up[iflex],
             np.array([[0, 0, 0], [0, t_lp, 0]]), r_t, m_t),
        Link("thumb_distal", "thumb_distal_joint", np.array([0.0, t_lp, 0.0]), eye, x_axis, iflex, c_t,
             c_t * lo[iflex], c_t * up[iflex], np.array([[0, 0, 0], [0, t_ld - r_t, 0]]), r_t, m_t),
    ))
    radii = [r_t]
    dist_len = [t_ld]
    for k, f in enumerate(names):
        i = jidx[f]
        chains.append((
            Link(f"{f}_proximal", f"{f}_proximal_joint", np.array([base_x[k], half[1], 0.0]), eye, x_axis, i, 1.0,
                 lo[i], up[i], np.array([[0, 0, 0], [0, lp[k], 0]]), r_f, m_f),
            Link(f"{f}_distal", f"{f}_distal_joint", np.array([0.0, lp[k], 0.0]), eye, x_axis, i, c,
                 c * lo[i], c * up[i], np.array([[0, 0, 0], [0, ld[k] - r_f, 0]]), r_f, m_f),
        ))
        radii.append(r_f)
        dist_len.append(ld[k])
    radii, dist_len = np.array(radii), np.array(dist_len)
    pad_shape = str(pads.get("shape", "box"))
    if pad_shape == "box":
        # a thin box on the palmar face; half_size = (across, along, thickness)
        pad_pos = np.column_stack([np.zeros(5), dist_len - radii, radii + pad_half[2] - 0.001])
        pad_point = pad_pos + np.array([0.0, 0.0, pad_half[2]])
    elif pad_shape == "ellipsoid":
        # an ellipsoid capping the fingertip (palmar face and tip); half_size = semi-axes
        # (across, along, palmar); centred on the phalanx axis so its tip meets the capsule's
        pad_pos = np.column_stack([np.zeros(5), dist_len - pad_half[1], np.zeros(5)])
        pad_point = pad_pos + np.array([0.0, 0.0, pad_half[2]])
    else:
        raise KsError(f"hand config [pads] shape must be 'box' or 'ellipsoid', got {pad_shape!r}", src)

    # palm in the flange frame: palm y along flange z, palm z along flange x (rolled by `roll`)
    Rm = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    Rroll = _rot_axis(np.array([0.0, 0.0, 1.0]), roll)
    palm_in_flange = np.eye(4)
    palm_in_flange[:3, :3] = Rroll @ Rm
    palm_in_flange[:3, 3] = [0.0, 0.0, adapter + half[1]]
    return HandGeometry(
        palm_half_size=half, palm_mass=palm_mass, chains=tuple(chains), pad_pos=pad_pos, pad_point=pad_point,
        pad_half_size=pad_half, pad_shape=pad_shape, pad_friction=pad_fric, pad_solref=pad_solref, palm_in_flange=palm_in_flange,
        adapter_length=adapter, adapter_mass=adapter_mass, joint_index=jidx,
    )


def _check_theta(hand: HandConfig, theta: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (hand.n_joints,):
        raise ValueError(f"expected {hand.n_joints} hand joint angles, got shape {theta.shape}")
    return theta


def _link_frames(geom: HandGeometry, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (L, 3, 3) and origins (L, 3) of every link in the palm frame (all chains, finger
    order), joint angles applied: the chains walked level by level, each level one stacked
    product (the same IEEE operations per link as the chain-by-chain loop ``p += R @ pos;
    R = R @ R_joint``)."""
    c = geom.link_consts
    a = (c.coeff * theta[c.actuator]).tolist()
    s = np.array([math.sin(x) for x in a])[:, None, None]
    cm = np.array([1.0 - math.cos(x) for x in a])[:, None, None]
    local = c.rot + s * c.rk + cm * c.rk2
    R = np.empty_like(local)
    p = np.empty((len(a), 3))
    for depth, (idx, parent) in enumerate(c.levels):
        if depth == 0:   # the palm frame is the identity: I @ x is x (0 + x turns a -0 offset into +0)
            p[idx] = c.pos[idx] + 0.0
            R[idx] = local[idx]
        elif len(idx) == 1:   # a level of one link (the thumb's third): the 2-d products, cheaper
            i, j = int(idx[0]), int(parent[0])
            p[i] = p[j] + R[j] @ c.pos[i]
            R[i] = R[j] @ local[i]
        else:
            p[idx] = p[parent] + np.matmul(R[parent], c.pos[idx][:, :, None])[:, :, 0]
            R[idx] = np.matmul(R[parent], local[idx])
    return R, p


def _chain_frames(geom: HandGeometry, theta: np.ndarray) -> list[list[np.ndarray]]:
    """Link frames (4, 4) in the palm frame for every chain, joint angles applied."""
    R, p = _link_frames(geom, theta)
    T = np.zeros((len(p), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = p
    T[:, 3, 3] = 1.0
    out, k = [], 0
    for chain in geom.chains:
        out.append(list(T[k:k + len(chain)]))
        k += len(chain)
    return out


def hand_link_frames(hand: HandConfig, theta: np.ndarray, geom: HandGeometry | None = None) -> dict[str, np.ndarray]:
    """Pose (4, 4) of every hand link in the palm frame, keyed by link (body) name."""
    geom = geom or hand_geometry(hand)
    frames = _chain_frames(geom, _check_theta(hand, theta))
    return {link.name: T for chain, fr in zip(geom.chains, frames) for link, T in zip(chain, fr)}


def fingertip_frames(hand: HandConfig, theta: np.ndarray, geom: HandGeometry | None = None) -> np.ndarray:
    """Pad frames in the palm frame, shape (5, 4, 4): origin at the pad point, axes of the
    distal phalanx (``x`` flexion axis, ``y`` along the phalanx, ``z`` the pad's outward normal)."""
    geom = geom or hand_geometry(hand)
    R, p = _link_frames(geom, _check_theta(hand, theta))
    return _tip_frames(geom, R, p, _tips(geom, R, p))


def _tips(geom: HandGeometry, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Pad points (5, 3) in the palm frame from the link frames."""
    last = geom.link_consts.last
    return np.matmul(R[last], geom.pad_point[:, :, None])[:, :, 0] + p[last]


def _tip_frames(geom: HandGeometry, R: np.ndarray, p: np.ndarray, tips: np.ndarray) -> np.ndarray:
    out = np.zeros((len(tips), 4, 4))
    out[:, :3, :3] = R[geom.link_consts.last]
    out[:, :3, 3] = tips
    out[:, 3, 3] = 1.0
    return out


def fingertip_positions(hand: HandConfig, theta: np.ndarray, geom: HandGeometry | None = None) -> np.ndarray:
    """Pad points (centre of each pad's contact face) in the palm frame.

    Parameters
    ----------
    hand : HandConfig
    theta : array, shape (J,)
        Actuated joint angles in ``hand.joints`` order (rad); distal joints follow the coupling.

    Returns
    -------
    p : array, shape (5, 3)
        Thumb, index, middle, ring, little (m).
    """
    return fingertip_frames(hand, theta, geom)[:, :3, 3]


def fingertip_jacobian(hand: HandConfig, theta: np.ndarray, geom: HandGeometry | None = None) -> np.ndarray:
    """Jacobian of the pad points with respect to the actuated joints (coupling included).

    Returns
    -------
    J : array, shape (5, 3, J)
        ``dp[f] = J[f] dtheta`` in the palm frame (m/rad); ``tau = J[f].T @ f_applied`` gives
        the actuator torques balancing a force ``f_applied`` the pad exerts on an object.
    """
    geom = geom or hand_geometry(hand)
    R, p = _link_frames(geom, _check_theta(hand, theta))
    return _tip_jacobian(geom, R, p, _tips(geom, R, p), hand.n_joints)


def fingertip_frames_jacobian(hand: HandConfig, theta: np.ndarray,
                              geom: HandGeometry | None = None) -> tuple[np.ndarray, np.ndarray]:
    """`fingertip_frames` and `fingertip_jacobian` at one posture from one pass over the chains
    (the same numbers as the two calls; the current law needs both every control step)."""
    geom = geom or hand_geometry(hand)
    R, p = _link_frames(geom, _check_theta(hand, theta))
    tips = _tips(geom, R, p)
    return _tip_frames(geom, R, p, tips), _tip_jacobian(geom, R, p, tips, hand.n_joints)


def _tip_jacobian(geom: HandGeometry, R: np.ndarray, p: np.ndarray, tips: np.ndarray, n_joints: int) -> np.ndarray:
    """The pad-point Jacobian (5, 3, J) from the link frames: every link's column ``w x (p - o)``
    at once (stacked products, element-wise cross), summed into its actuator in link order."""
    c = geom.link_consts
    w = np.einsum("lij,lj->li", R, c.axis)
    d = tips[c.finger] - p
    cols = np.empty_like(w)   # np.cross(w, d), its arithmetic written out (np.cross's overhead dominates)
    cols[:, 0] = w[:, 1] * d[:, 2] - w[:, 2] * d[:, 1]
    cols[:, 1] = w[:, 2] * d[:, 0] - w[:, 0] * d[:, 2]
    cols[:, 2] = w[:, 0] * d[:, 1] - w[:, 1] * d[:, 0]
    J = np.zeros((len(tips), n_joints, 3))
    np.add.at(J, (c.finger, c.actuator), c.coeff[:, None] * cols)   # unbuffered: in link order, as a loop adds
    return J.transpose(0, 2, 1).copy()


def tcp_in_palm(hand: HandConfig, geom: HandGeometry | None = None) -> np.ndarray:
    """Grasp centre (the ``tcp`` site) in the palm frame, shape (3,): the midpoint between the
    thumb pad point and the mean of the index and middle pad points at the nominal posture."""
    p = fingertip_positions(hand, hand.nominal, geom)
    return 0.5 * (p[0] + 0.5 * (p[1] + p[2]))


def palm_in_flange(hand: HandConfig, geom: HandGeometry | None = None) -> np.ndarray:
    """Pose (4, 4) of the palm frame in the Panda's flange frame."""
    return (geom or hand_geometry(hand)).palm_in_flange.copy()


def robot_fingertips(q: np.ndarray, hand: HandConfig, theta: np.ndarray,
                     base: np.ndarray | None = None, geom: HandGeometry | None = None) -> np.ndarray:
    """Pad points in the world, shape (5, 3): arm FK, mount and hand FK chained.

    ``base`` (4, 4) is the arm base pose in the world (default identity).
    """
    geom = geom or hand_geometry(hand)
    T = (np.eye(4) if base is None else np.asarray(base, dtype=float)) @ panda_fk(q) @ geom.palm_in_flange
    p = fingertip_positions(hand, theta, geom)
    return p @ T[:3, :3].T + T[:3, 3]
