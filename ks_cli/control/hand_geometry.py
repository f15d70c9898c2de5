"""The simulated Inspire-style hand's geometry (links, pads, mount), derived from ``hand.toml``.

Pure numpy (no MuJoCo): the same numbers generate the hand's MJCF (`ks_cli.sim.robot`) and its
forward kinematics (`ks_cli.control.kinematics`).

Palm frame: origin at the palm box centre, ``x`` across the palm towards the thumb side, ``y``
along the fingers, ``z`` the palm normal (the fingers close towards ``+z``). Each of index,
middle, ring and little has a proximal joint (the actuated angle ``theta``) and a distal joint
coupled as ``distal = coupling * proximal`` (``hand.toml`` ``coupling``); the thumb has a
rotation joint about the palm's ``-y`` axis (swinging it from lateral ``+x`` to the palm normal
``+z``) and a flexion joint with its own coupled distal joint (``[thumb_sim]``). Each phalanx
frame has ``y`` along the phalanx, ``x`` the flexion axis and ``z`` the palmar side; the
fingertip pad (the tactile sensor) sits on the palmar side of the distal phalanx, and the
*pad point* returned by `ks_cli.control.kinematics.fingertip_positions` is the centre of the pad's outer (contact) face.
Finger order everywhere: thumb, index, middle, ring, little (`FINGERS`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.errors import KsError

#: Finger order everywhere (the one definition of the finger names).
FINGERS = ("thumb", "index", "middle", "ring", "little")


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
