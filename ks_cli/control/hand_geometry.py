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

from ks_cli.config import FINGER_NAMES, HandConfig
from ks_cli.errors import KsError

#: Finger order everywhere: the thumb, then the hand config's ``[fingers]`` (`FINGER_NAMES`).
FINGERS = ("thumb", *FINGER_NAMES)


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
        # axis, and each link's parent link (-1: the palm)
        links = [(f, j, link) for f, chain in enumerate(self.chains) for j, link in enumerate(chain)]
        rot, rk, rk2 = [], [], []
        for _, _, link in links:
            u = link.axis / np.linalg.norm(link.axis)
            K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
            rot.append(link.rot)
            rk.append(link.rot @ K)
            rk2.append(link.rot @ K @ K)
        start = np.cumsum([0] + [len(c) for c in self.chains])
        consts = _LinkConsts(
            rot=np.array(rot), rk=np.array(rk), rk2=np.array(rk2),
            pos=np.array([link.pos for _, _, link in links], dtype=float),
            actuator=np.array([link.actuator for _, _, link in links], dtype=int),
            coeff=np.array([link.coeff for _, _, link in links], dtype=float),
            finger=np.array([f for f, _, _ in links], dtype=int),
            axis=np.array([link.axis for _, _, link in links], dtype=float),
            parent=np.array([int(start[f]) + j - 1 if j else -1 for f, j, _ in links], dtype=int),
            last=start[1:] - 1)
        object.__setattr__(self, "link_consts", consts)


@dataclass(frozen=True)
class _LinkConsts:
    """The constants of `ks_cli.control.kinematics`' chain kernels, stacked over the L links (finger
    order); ``parent`` is each link's parent link (-1: the palm)."""

    rot: np.ndarray
    rk: np.ndarray
    rk2: np.ndarray
    pos: np.ndarray
    actuator: np.ndarray
    coeff: np.ndarray
    finger: np.ndarray
    axis: np.ndarray
    parent: np.ndarray
    last: np.ndarray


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
    src = hand.source
    palm, fingers, thumb = (hand.need(t, "the simulated hand's geometry") for t in ("palm", "fingers", "thumb"))
    needed = ("thumb_rotation", "thumb_flexion", "index", "middle", "ring", "little")
    missing = [j for j in needed if j not in hand.joints]
    if missing:
        raise KsError(f"the simulated hand needs the joints {list(needed)}; missing {missing}", src)
    jidx = {j: hand.joints.index(j) for j in needed}
    tsim, mount, pads = hand.thumb_sim, hand.mount, hand.pads

    # every value is typed and range-checked by ks_cli.config.load_hand (positive sizes and masses,
    # list lengths, pad friction and solref)
    half = np.asarray(palm.half_size, dtype=float)
    palm_mass = palm.mass
    names = list(fingers.names)
    base_x = np.asarray(fingers.base_x, dtype=float)
    lp = np.asarray(fingers.proximal_length, dtype=float)
    ld = np.asarray(fingers.distal_length, dtype=float)
    r_f, m_f = fingers.radius, fingers.phalanx_mass
    t_base = np.asarray(thumb.base, dtype=float)
    t_lm, t_lp, t_ld = thumb.metacarpal_length, thumb.proximal_length, thumb.distal_length
    r_t, m_t = thumb.radius, thumb.phalanx_mass
    r0, c_t = tsim.rotation_offset, tsim.distal_coupling
    pad_half = np.asarray(pads.half_size, dtype=float)
    pad_fric = np.asarray(pads.friction, dtype=float)
    pad_solref = np.asarray(pads.solref, dtype=float)
    adapter, adapter_mass, roll = mount.adapter_length, mount.adapter_mass, mount.roll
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
    pad_shape = pads.shape
    if pad_shape == "box":
        # a thin box on the palmar face; half_size = (across, along, thickness)
        pad_pos = np.column_stack([np.zeros(5), dist_len - radii, radii + pad_half[2] - 0.001])
        pad_point = pad_pos + np.array([0.0, 0.0, pad_half[2]])
    else:  # "ellipsoid" (the parser admits only these two)
        # an ellipsoid capping the fingertip (palmar face and tip); half_size = semi-axes
        # (across, along, palmar); centred on the phalanx axis so its tip meets the capsule's
        pad_pos = np.column_stack([np.zeros(5), dist_len - pad_half[1], np.zeros(5)])
        pad_point = pad_pos + np.array([0.0, 0.0, pad_half[2]])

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
