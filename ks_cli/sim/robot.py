"""The simulated robot: a Franka-Panda-like 7-DOF arm with an Inspire-style hand, MJCF by code.

`robot_fragment` generates the arm and hand as an `MjcfFragment` (see `ks_cli.sim.mjcf`) from the
one hand description (``ks_cli/data/hand.toml``); every number comes from
`ks_cli.control.kinematics` (the Panda's modified DH chain, `hand_geometry`), so MuJoCo's site
positions equal the numpy kinematics (tested to < 1e-6 m).

Model
-----
* Arm: bodies ``panda_link0..7`` placed by the Panda's modified DH parameters, hinge joints
  ``panda_joint1..7`` (Franka's limits), capsule geoms with Franka's link masses (inertia from the
  capsules), ``gravcomp="1"`` on every robot body (the real arm compensates its own gravity), and
  stiff joint position servos ``panda_actuator1..7`` (kp 4500/3500/2000 N m/rad, kv 450/350/200,
  torque limited to Franka's 87/12 N m). Differential IK drives them by writing joint targets to
  ``ctrl`` every control step.
* Hand: a palm box on a short adapter at the flange (palm ``y`` along the flange ``z``, palm
  normal along the flange ``x``), four two-phalanx fingers and a three-link thumb (rotation,
  flexion, coupled distal). Each distal joint follows its driving joint through an
  ``<equality joint>`` (``distal = coupling * proximal``). Six actuators named exactly as the
  ``hand.toml`` joints drive the proximal (or thumb) joints, in one of two models
  (``hand_actuation``):

  - ``"current"``: DC motors driven by current, as on the real hand and in the paper: MuJoCo
    ``<motor gear="n K_m">`` whose ``ctrl`` is the current ``I`` (A), so the joint torque is
    ``tau = n K_m I`` (``gear_ratio``, ``motor_constant`` of ``[actuation]``), and the current
    limit ``|I| <= current_max`` is the actuator's ctrl range (MuJoCo clamps it;
    `RobotHandles.set_hand_currents` clips it too). Any position loop (approach, preshape) runs
    in the controller and writes currents (`ks_cli.control.motor.position_loop_currents`).
  - ``"position"`` (the default until the task layer drives currents): joint position servos
    (``[servo]`` kp, kv) whose torque is limited to the same ``n K_m I_max``.

  The per-actuator current limits are set so the peak pad-normal force at the nominal posture is
  the Inspire RH56DFX's published figure: thumb 15 N, fingers 7 N (``fingertip_force_max``,
  `ks_cli.control.motor.peak_fingertip_forces`; sources in docs/simulation.md).
* Tactile pads: a thin box geom ``<finger>_pad`` on the palmar side of each distal phalanx
  (friction from ``[pads]``, ``condim 4``) and a site of the same name at the centre of its
  contact face; ``tcp`` (grasp centre), ``palm`` and ``flange`` sites.
* Geom groups: hand geoms in group `HAND_GEOM_GROUP` (4), arm geoms in `ARM_GEOM_GROUP` (3): the
  depth camera sees them by default (self-occlusion) and can exclude them
  (`ks_cli.sim.camera.SCENE_ONLY`). Robot geoms have ``contype=2 conaffinity=1``: they
  collide with the world's ordinary geoms (``contype=conaffinity=1``) but never with each
  other (no self-collision); pads have ``contype=6`` (bit 4 for pad-only calibration obstacles).

All names carry ``name_prefix``; `RobotLayout` lists them and `RobotHandles` resolves them to
index arrays of a compiled ``mujoco.MjModel``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.control.kinematics import (
    FINGERS,
    PANDA_DH,
    PANDA_FLANGE_D,
    PANDA_LINK_MASSES,
    PANDA_LOWER,
    PANDA_TORQUE_LIMIT,
    PANDA_UPPER,
    HandGeometry,
    hand_geometry,
    tcp_in_palm,
)
from ks_cli.errors import KsError
from ks_cli.sim.mjcf import MjcfFragment, compile_mjcf
from ks_cli.transforms import quat_wxyz_from_matrix

HAND_GEOM_GROUP = 4
ARM_GEOM_GROUP = 3
ROBOT_CONTYPE = 2
ROBOT_CONAFFINITY = 1
#: Pads also carry contype bit 4, so calibration obstacles (``contype=0 conaffinity=4``) touch
#: only the pads.
PAD_CONTYPE = 6

ARM_KP = np.array([4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0])
ARM_KV = np.array([450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0])
ARM_ARMATURE = 0.1
_ARM_RADII = (0.065, 0.06, 0.06, 0.055, 0.055, 0.05, 0.045, 0.04)

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
ARM_ACTUATORS = tuple(f"panda_actuator{i}" for i in range(1, 8))


def _f(v: Any) -> str:
    return " ".join(f"{float(x):.10g}" for x in np.atleast_1d(v))



# ------------------------------------------------------------------------------------ layout
@dataclass(frozen=True)
class RobotLayout:
    """Names of everything the controller touches (all with the model's prefix).

    Attributes
    ----------
    arm_joints, arm_actuators : 7 names each.
    hand_actuators : one per ``hand.joints`` entry, same order (named as the joints).
    hand_joints : the joint each hand actuator drives, same order.
    coupled : ``(distal_joint, driving_joint, coeff)`` triples (``<equality joint>``).
    pad_geoms, pad_sites : thumb, index, middle, ring, little.
    tcp_site, palm_site, flange_site, palm_body, base_body : names.
    hand_bodies, arm_bodies : body names of the hand (palm and below) and of the arm links.
    """

    prefix: str
    arm_joints: tuple[str, ...]
    arm_actuators: tuple[str, ...]
    hand_actuators: tuple[str, ...]
    hand_joints: tuple[str, ...]
    coupled: tuple[tuple[str, str, float], ...]
    pad_geoms: tuple[str, ...]
    pad_sites: tuple[str, ...]
    tcp_site: str
    palm_site: str
    flange_site: str
    palm_body: str
    base_body: str
    hand_bodies: tuple[str, ...] = ()
    arm_bodies: tuple[str, ...] = ()
    hand_geom_group: int = HAND_GEOM_GROUP
    arm_geom_group: int = ARM_GEOM_GROUP


def robot_layout(hand: HandConfig, name_prefix: str = "", geom: HandGeometry | None = None) -> RobotLayout:
    """The names `robot_fragment` generates for ``hand`` with ``name_prefix``."""
    geom = geom or hand_geometry(hand)
    p = name_prefix
    driver = {}
    coupled = []
    for chain in geom.chains:
        for link in chain:
            jname = hand.joints[link.actuator]
            if link.coeff == 1.0 and jname not in driver:
                driver[jname] = p + link.joint
            else:
                coupled.append((p + link.joint, driver[jname], float(link.coeff)))
    return RobotLayout(
        prefix=p,
        arm_joints=tuple(p + j for j in ARM_JOINTS),
        arm_actuators=tuple(p + a for a in ARM_ACTUATORS),
        hand_actuators=tuple(p + j for j in hand.joints),
        hand_joints=tuple(driver[j] for j in hand.joints),
        coupled=tuple(coupled),
        pad_geoms=tuple(f"{p}{f}_pad" for f in FINGERS),
        pad_sites=tuple(f"{p}{f}_pad" for f in FINGERS),
        tcp_site=p + "tcp",
        palm_site=p + "palm",
        flange_site=p + "flange",
        palm_body=p + "palm",
        base_body=p + "panda_link0",
        hand_bodies=(p + "palm",) + tuple(p + link.name for chain in geom.chains for link in chain),
        arm_bodies=tuple(f"{p}panda_link{i}" for i in range(8)),
    )


# ------------------------------------------------------------------------------------- MJCF
#: The hand's actuator models: ``"position"`` servos (torque-limited joint position loops inside
#: MuJoCo) or ``"current"`` (DC motors: the controller writes currents in A).
HAND_ACTUATIONS = ("position", "current")


def _servo(hand: HandConfig) -> dict[str, Any]:
    from ks_cli.control.motor import motor_params

    sv = hand.servo   # parsed and range-checked by ks_cli.config.load_hand
    out: dict[str, Any] = {"kp": sv.kp, "kv": sv.kv, "damping": sv.joint_damping, "armature": sv.armature}
    mp = motor_params(hand)
    out["torque_per_amp"] = mp.torque_per_amp
    out["imax"] = mp.current_limit
    out["tau_max"] = mp.torque_max
    return out


def hand_torque_limit(hand: HandConfig) -> np.ndarray:
    """Torque limits (J,) (N m) of the hand actuators: ``gear_ratio * motor_constant * current_max``."""
    return np.asarray(_servo(hand)["tau_max"], dtype=float)


def _check_actuation(hand_actuation: str) -> None:
    if hand_actuation not in HAND_ACTUATIONS:
        raise KsError(f"unknown hand actuation {hand_actuation!r}; expected one of {list(HAND_ACTUATIONS)}")


def _hand_body_xml(hand: HandConfig, geom: HandGeometry, p: str, pos: np.ndarray, quat: np.ndarray,
                   indent: str, gravcomp: bool) -> str:
    g = HAND_GEOM_GROUP
    col = f'contype="{ROBOT_CONTYPE}" conaffinity="{ROBOT_CONAFFINITY}" group="{g}"'
    pad_col = f'contype="{PAD_CONTYPE}" conaffinity="{ROBOT_CONAFFINITY}" group="{g}"'
    gc = ' gravcomp="1"' if gravcomp else ""
    sv = _servo(hand)
    half = geom.palm_half_size
    lines = [
        f'{indent}<body name="{p}palm" pos="{_f(pos)}" quat="{_f(quat)}"{gc}>',
        f'{indent}  <geom name="{p}palm_geom" type="box" size="{_f(half)}" mass="{geom.palm_mass:g}" {col} rgba="0.25 0.25 0.28 1"/>',
        f'{indent}  <site name="{p}palm" pos="0 0 0" size="0.004" group="{g}"/>',
        f'{indent}  <site name="{p}tcp" pos="{_f(tcp_in_palm(hand, geom))}" size="0.004" group="{g}" rgba="1 0 0 1"/>',
    ]
    for f, chain in enumerate(geom.chains):
        ind = indent + "  "
        closes = []
        for k, link in enumerate(chain):
            lo, up = sorted((link.lower, link.upper))
            lines += [
                f'{ind}<body name="{p}{link.name}" pos="{_f(link.pos)}" quat="{_f(quat_wxyz_from_matrix(link.rot))}"{gc}>',
                f'{ind}  <joint name="{p}{link.joint}" type="hinge" axis="{_f(link.axis)}" range="{lo:.10g} {up:.10g}" '
                f'damping="{sv["damping"]:g}" armature="{sv["armature"]:g}" limited="true"/>',
                f'{ind}  <geom name="{p}{link.name}_geom" type="capsule" fromto="{_f(link.capsule.ravel())}" '
                f'size="{link.radius:g}" mass="{link.mass:g}" {col} rgba="0.75 0.75 0.78 1"/>',
            ]
            if k == len(chain) - 1:
                lines += [
                    f'{ind}  <geom name="{p}{FINGERS[f]}_pad" type="{geom.pad_shape}" pos="{_f(geom.pad_pos[f])}" size="{_f(geom.pad_half_size)}" '
                    f'mass="0.001" friction="{_f(geom.pad_friction)}" condim="4" solref="{_f(geom.pad_solref)}" priority="1" {pad_col} '
                    f'rgba="0.9 0.5 0.1 1"/>',
                    f'{ind}  <site name="{p}{FINGERS[f]}_pad" pos="{_f(geom.pad_point[f])}" size="0.003" group="{g}"/>',
                ]
            closes.append(f"{ind}</body>")
            ind += "  "
        lines += closes[::-1]
    lines.append(f"{indent}</body>")
    return "\n".join(lines)


def _hand_control_xml(hand: HandConfig, layout: RobotLayout, hand_actuation: str = "position") -> tuple[str, str]:
    _check_actuation(hand_actuation)
    sv = _servo(hand)
    act = []
    for k, (name, joint, lo, up) in enumerate(zip(layout.hand_actuators, layout.hand_joints, hand.lower, hand.upper)):
        if hand_actuation == "current":
            # a DC motor behind its gear: ctrl is the current I (A), torque = (n K_m) I, and
            # MuJoCo clamps ctrl to the current limit
            act.append(f'    <motor name="{name}" joint="{joint}" gear="{sv["torque_per_amp"]:.10g}" ctrllimited="true" '
                       f'ctrlrange="{-sv["imax"][k]:.10g} {sv["imax"][k]:.10g}"/>')
        else:
            act.append(
                f'    <position name="{name}" joint="{joint}" kp="{sv["kp"]:g}" kv="{sv["kv"]:g}" ctrlrange="{lo:.10g} {up:.10g}" '
                f'forcerange="{-sv["tau_max"][k]:.10g} {sv["tau_max"][k]:.10g}"/>'
            )
    eq = [
        f'    <joint name="{distal}_coupling" joint1="{distal}" joint2="{drv}" polycoef="0 {c:.10g} 0 0 0" solref="0.004 1"/>'
        for distal, drv, c in layout.coupled
    ]
    return "\n".join(act), "\n".join(eq)


def robot_fragment(
    hand: HandConfig,
    *,
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    base_quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
    name_prefix: str = "",
    hand_actuation: str = "position",
) -> MjcfFragment:
    """MJCF of the arm and hand (module doc), the arm's base at ``base_pos`` (m) / ``base_quat_wxyz``.

    ``hand_actuation``: ``"position"`` (joint position servos, torque-limited at ``n K_m I_max``)
    or ``"current"`` (DC motors driven by current, module doc).

    Returns
    -------
    MjcfFragment
        ``worldbody`` (the robot), ``actuator`` (7 arm servos + the hand's actuators),
        ``equality`` (distal couplings). Use `robot_layout` for the names.
    """
    _check_actuation(hand_actuation)
    geom = hand_geometry(hand)
    layout = robot_layout(hand, name_prefix, geom)
    p = name_prefix
    col = f'contype="{ROBOT_CONTYPE}" conaffinity="{ROBOT_CONAFFINITY}" group="{ARM_GEOM_GROUP}"'
    rgba = 'rgba="0.92 0.92 0.95 1"'
    lines = [
        f'    <body name="{p}panda_link0" pos="{_f(base_pos)}" quat="{_f(base_quat_wxyz)}">',
        f'      <geom name="{p}panda_link0_geom" type="cylinder" fromto="0 0 0 0 0 0.14" size="{_ARM_RADII[0]}" mass="2.8" {col} {rgba}/>',
    ]
    ind = "      "
    nexts = [PANDA_DH[i + 1] for i in range(6)] + [None]
    for i in range(7):
        a, d, alpha = PANDA_DH[i]
        pos = np.array([a, -d * np.sin(alpha), d * np.cos(alpha)])
        quat = np.array([np.cos(alpha / 2), np.sin(alpha / 2), 0.0, 0.0])
        r = _ARM_RADII[i + 1]
        m = PANDA_LINK_MASSES[i]
        lines.append(f'{ind}<body name="{p}panda_link{i + 1}" pos="{_f(pos)}" quat="{_f(quat)}" gravcomp="1">')
        lines.append(
            f'{ind}  <joint name="{p}panda_joint{i + 1}" type="hinge" axis="0 0 1" range="{PANDA_LOWER[i]:.10g} {PANDA_UPPER[i]:.10g}" '
            f'armature="{ARM_ARMATURE:g}" damping="1" limited="true"/>'
        )
        if i == 0:
            seg = np.array([0, 0, -0.19, 0, 0, -0.02])
        elif i == 6:
            seg = np.array([0, 0, -0.02, 0, 0, PANDA_FLANGE_D - 0.03])
        else:
            an, dn, aln = nexts[i]
            nxt = np.array([an, -dn * np.sin(aln), dn * np.cos(aln)])
            seg = np.concatenate([np.zeros(3), nxt]) if np.linalg.norm(nxt) > 1e-9 else None
        if seg is None:
            lines.append(f'{ind}  <geom name="{p}panda_link{i + 1}_geom" type="sphere" size="{r:g}" mass="{m:g}" {col} {rgba}/>')
        else:
            lines.append(f'{ind}  <geom name="{p}panda_link{i + 1}_geom" type="capsule" fromto="{_f(seg)}" size="{r:g}" mass="{m:g}" {col} {rgba}/>')
        ind += "  "
    # flange, adapter and hand inside link 7
    lines.append(f'{ind}<site name="{p}flange" pos="0 0 {PANDA_FLANGE_D:.10g}" size="0.005" group="{ARM_GEOM_GROUP}"/>')
    if geom.adapter_length > 0:
        lines.append(
            f'{ind}<geom name="{p}hand_adapter_geom" type="cylinder" fromto="0 0 {PANDA_FLANGE_D:.10g} 0 0 '
            f'{PANDA_FLANGE_D + geom.adapter_length:.10g}" size="0.03" mass="{geom.adapter_mass:g}" '
            f'contype="{ROBOT_CONTYPE}" conaffinity="{ROBOT_CONAFFINITY}" group="{HAND_GEOM_GROUP}" rgba="0.2 0.2 0.2 1"/>'
        )
    T = geom.palm_in_flange
    palm_pos = T[:3, 3] + np.array([0.0, 0.0, PANDA_FLANGE_D])
    lines.append(_hand_body_xml(hand, geom, p, palm_pos, quat_wxyz_from_matrix(T[:3, :3]), ind, gravcomp=True))
    for _ in range(7):
        ind = ind[:-2]
        lines.append(f"{ind}</body>")
    lines.append("    </body>")
    arm_act = [
        f'    <position name="{p}panda_actuator{i + 1}" joint="{p}panda_joint{i + 1}" kp="{ARM_KP[i]:g}" kv="{ARM_KV[i]:g}" '
        f'ctrlrange="{PANDA_LOWER[i]:.10g} {PANDA_UPPER[i]:.10g}" forcerange="{-PANDA_TORQUE_LIMIT[i]:g} {PANDA_TORQUE_LIMIT[i]:g}"/>'
        for i in range(7)
    ]
    hand_act, eq = _hand_control_xml(hand, layout, hand_actuation)
    return MjcfFragment(worldbody="\n".join(lines), actuator="\n".join(arm_act) + "\n" + hand_act, equality=eq)


def hand_fragment(
    hand: HandConfig,
    *,
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.5),
    base_quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
    name_prefix: str = "",
    gravcomp: bool = True,
    hand_actuation: str = "position",
) -> MjcfFragment:
    """The hand alone, its palm frame fixed in the world at ``base_pos`` / ``base_quat_wxyz``.

    Same names as in `robot_fragment` minus the arm (for calibration rigs and tests); a
    `RobotHandles` built on it has empty arm arrays (pass ``arm=False``).
    """
    geom = hand_geometry(hand)
    layout = robot_layout(hand, name_prefix, geom)
    body = _hand_body_xml(hand, geom, name_prefix, np.asarray(base_pos, float), np.asarray(base_quat_wxyz, float),
                          "    ", gravcomp)
    act, eq = _hand_control_xml(hand, layout, hand_actuation)
    return MjcfFragment(worldbody=body, actuator=act, equality=eq)


# ------------------------------------------------------------------------ user-supplied MJCF
#: Keys of the joint/name map accepted by `robot_fragment_from_file`.
MAP_KEYS = ARM_JOINTS + ARM_ACTUATORS + tuple(f"{f}_pad" for f in FINGERS) + ("tcp", "palm", "flange", "palm_body",
                                                                             "base_body")


def robot_fragment_from_file(path: str | Path, joint_map: Mapping[str, str], hand: HandConfig) -> tuple[MjcfFragment, RobotLayout]:
    """Use the user's own arm + hand MJCF with a name map instead of the generated robot.

    Parameters
    ----------
    path : an MJCF file whose ``<worldbody>`` holds the robot (asset ``file=`` paths are resolved
        against the file's folder and its ``<compiler meshdir/texturedir/assetdir>``); it must
        declare ``<compiler angle="radian"/>``. Its ``<option>`` is ignored (the world's applies).
    joint_map : maps this project's names to the file's names: ``panda_joint1..7``,
        ``panda_actuator1..7``, each ``hand.joints`` name (the hand actuator) and
        ``<joint>_joint`` (the joint it drives), ``thumb_pad`` .. ``little_pad`` (pad geoms;
        sites of the same name are expected), ``tcp``, ``palm``, ``flange`` (sites),
        ``palm_body``, ``base_body``. A missing key keeps this project's name.
    hand : the hand description (joint order).

    Returns
    -------
    (fragment, layout) : the file's sections as an `MjcfFragment` and the names to drive it.
        Distal couplings are whatever the file's own ``<equality>`` holds.
    """
    path = Path(path)
    if not path.is_file():
        raise KsError("no such MJCF file", path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise KsError(f"not valid MJCF XML ({exc})", path) from None
    if root.tag != "mujoco":
        raise KsError("not an MJCF file (root element is not <mujoco>)", path)
    unknown = sorted(set(joint_map) - set(MAP_KEYS) - set(hand.joints) - {f"{j}_joint" for j in hand.joints})
    if unknown:
        raise KsError(f"joint map has unknown keys {unknown}", path)
    comp = root.find("compiler")
    if comp is None or comp.get("angle", "degree") != "radian":
        raise KsError('MJCF angles must be in radians: add <compiler angle="radian"/> (the assembled world uses '
                      "radians; MJCF's default is degrees)", path)
    dirs = {"mesh": "", "hfield": "", "texture": "", "skin": ""}
    if comp is not None:
        base = comp.get("assetdir", "")
        dirs = {k: comp.get("meshdir" if k in ("mesh", "skin", "hfield") else "texturedir", base) for k in dirs}
        if comp.get("meshdir") is None:
            dirs["mesh"] = dirs["skin"] = dirs["hfield"] = base
    for tag, sub in dirs.items():
        for el in root.iter(tag):
            if el.get("file"):
                el.set("file", str((path.parent / sub / el.get("file")).resolve()))
    frag = {}
    for section in ("asset", "default", "worldbody", "actuator", "sensor", "contact", "equality", "tendon"):
        el = root.find(section)
        frag[section] = "" if el is None else "\n".join(ET.tostring(c, encoding="unicode") for c in el)
    if not frag["worldbody"].strip():
        raise KsError("MJCF file has an empty <worldbody>", path)
    m = dict(joint_map)
    layout = RobotLayout(
        prefix="",
        arm_joints=tuple(m.get(j, j) for j in ARM_JOINTS),
        arm_actuators=tuple(m.get(a, a) for a in ARM_ACTUATORS),
        hand_actuators=tuple(m.get(j, j) for j in hand.joints),
        hand_joints=tuple(m.get(f"{j}_joint", f"{j}_joint") for j in hand.joints),
        coupled=(),
        pad_geoms=tuple(m.get(f"{f}_pad", f"{f}_pad") for f in FINGERS),
        pad_sites=tuple(m.get(f"{f}_pad", f"{f}_pad") for f in FINGERS),
        tcp_site=m.get("tcp", "tcp"),
        palm_site=m.get("palm", "palm"),
        flange_site=m.get("flange", "flange"),
        palm_body=m.get("palm_body", "palm"),
        base_body=m.get("base_body", "panda_link0"),
    )
    return MjcfFragment(**frag), layout


# ------------------------------------------------------------------------------- handles
@dataclass(eq=False)
class RobotHandles:
    """Index arrays of the robot in a compiled model, for fast access every control step.

    Parameters
    ----------
    model : mujoco.MjModel
    layout : RobotLayout (names; from `robot_layout` or `robot_fragment_from_file`)
    arm : bool
        False for a hand-only model (`hand_fragment`): arm arrays are empty.

    Attributes
    ----------
    arm_qpos, arm_dof, arm_act : int arrays (7,) (qpos address, dof address, actuator id).
    hand_qpos, hand_dof, hand_act : int arrays (J,) of the driving joints / hand actuators in
        ``hand.joints`` order.
    coupled_qpos : int array (C,) qpos of the coupled distal joints; ``coupled_src`` (C,) index
        into ``hand_qpos``; ``coupled_coeff`` (C,).
    pad_geoms, pad_sites : int arrays (5,).
    tcp_site, palm_site, flange_site, palm_body, base_body : ints (-1 when absent).
    hand_geoms, robot_geoms : int arrays of all hand geoms / all robot geoms.
    hand_bodies : int array of the hand's body ids.
    hand_actuation : ``"position"`` or ``"current"``, read off the model (a hand actuator with no
        bias term is a motor: ``"current"``).
    hand_torque_per_amp : (J,) ``n K_m`` (N m/A) of current-driven hand motors (the actuators'
        gear); NaN for position servos.
    hand_current_max : (J,) current limits (A) of current-driven motors (their ctrl range); NaN
        for position servos.
    """

    model: Any
    layout: RobotLayout
    arm: bool = True
    arm_qpos: np.ndarray = field(init=False)
    arm_dof: np.ndarray = field(init=False)
    arm_act: np.ndarray = field(init=False)
    hand_qpos: np.ndarray = field(init=False)
    hand_dof: np.ndarray = field(init=False)
    hand_act: np.ndarray = field(init=False)
    coupled_qpos: np.ndarray = field(init=False)
    coupled_src: np.ndarray = field(init=False)
    coupled_coeff: np.ndarray = field(init=False)
    pad_geoms: np.ndarray = field(init=False)
    pad_sites: np.ndarray = field(init=False)
    hand_geoms: np.ndarray = field(init=False)
    robot_geoms: np.ndarray = field(init=False)
    hand_bodies: np.ndarray = field(init=False)
    hand_actuation: str = field(init=False)
    hand_torque_per_amp: np.ndarray = field(init=False)
    hand_current_max: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        import mujoco

        m, lay = self.model, self.layout

        def oid(kind: Any, name: str, what: str) -> int:
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise KsError(f"the MuJoCo model has no {what} named {name!r}")
            return i

        J, A, G, S, B = (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_GEOM,
                         mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_BODY)
        if self.arm:
            aj = [oid(J, n, "joint") for n in lay.arm_joints]
            self.arm_qpos = m.jnt_qposadr[aj].astype(int)
            self.arm_dof = m.jnt_dofadr[aj].astype(int)
            self.arm_act = np.array([oid(A, n, "actuator") for n in lay.arm_actuators], dtype=int)
        else:
            self.arm_qpos = self.arm_dof = self.arm_act = np.zeros(0, dtype=int)
        hj = [oid(J, n, "joint") for n in lay.hand_joints]
        self.hand_qpos = m.jnt_qposadr[hj].astype(int)
        self.hand_dof = m.jnt_dofadr[hj].astype(int)
        self.hand_act = np.array([oid(A, n, "actuator") for n in lay.hand_actuators], dtype=int)
        motor = np.asarray(m.actuator_biastype[self.hand_act]) == int(mujoco.mjtBias.mjBIAS_NONE)
        if motor.all() and self.hand_act.size:
            self.hand_actuation = "current"
            self.hand_torque_per_amp = np.asarray(m.actuator_gear[self.hand_act, 0], dtype=float).copy()
            self.hand_current_max = np.asarray(m.actuator_ctrlrange[self.hand_act, 1], dtype=float).copy()
        else:
            self.hand_actuation = "position"
            self.hand_torque_per_amp = np.full(self.hand_act.size, np.nan)
            self.hand_current_max = np.full(self.hand_act.size, np.nan)
        cj = [oid(J, d, "joint") for d, _, _ in lay.coupled]
        self.coupled_qpos = m.jnt_qposadr[cj].astype(int) if cj else np.zeros(0, dtype=int)
        self.coupled_src = np.array([lay.hand_joints.index(s) for _, s, _ in lay.coupled], dtype=int)
        self.coupled_coeff = np.array([c for _, _, c in lay.coupled], dtype=float)
        self.pad_geoms = np.array([oid(G, n, "geom") for n in lay.pad_geoms], dtype=int)
        self.pad_sites = np.array([oid(S, n, "site") for n in lay.pad_sites], dtype=int)
        self.tcp_site = oid(S, lay.tcp_site, "site")
        self.palm_site = oid(S, lay.palm_site, "site")
        self.flange_site = mujoco.mj_name2id(m, S, lay.flange_site)
        self.palm_body = oid(B, lay.palm_body, "body")
        self.base_body = mujoco.mj_name2id(m, B, lay.base_body)
        # hand bodies: the palm's subtree
        bodies = [b for b in range(m.nbody) if self._in_subtree(b, self.palm_body)]
        self.hand_bodies = np.array(bodies, dtype=int)
        self.hand_geoms = np.flatnonzero(np.isin(m.geom_bodyid, self.hand_bodies))
        root = self.base_body if self.base_body >= 0 else self.palm_body
        robot_bodies = [b for b in range(m.nbody) if self._in_subtree(b, root)]
        self.robot_geoms = np.flatnonzero(np.isin(m.geom_bodyid, robot_bodies))

    def _in_subtree(self, b: int, root: int) -> bool:
        while b > 0:
            if b == root:
                return True
            b = int(self.model.body_parentid[b])
        return root == 0

    # ---- state access
    def arm_q(self, data: Any) -> np.ndarray:
        """Arm joint angles (7,) (rad), a copy."""
        return data.qpos[self.arm_qpos].copy()

    def hand_theta(self, data: Any) -> np.ndarray:
        """Actuated hand joint angles (J,) in ``hand.joints`` order (rad), a copy."""
        return data.qpos[self.hand_qpos].copy()

    def set_arm_q(self, data: Any, q: np.ndarray, *, ctrl: bool = True) -> None:
        """Set the arm's joint angles (and the servo targets, by default); zero the velocities."""
        q = np.asarray(q, dtype=float)
        data.qpos[self.arm_qpos] = q
        data.qvel[self.arm_dof] = 0.0
        if ctrl:
            data.ctrl[self.arm_act] = q

    def set_hand_theta(self, data: Any, theta: np.ndarray, *, ctrl: bool = True) -> None:
        """Set the hand's actuated joints and their coupled distal joints (and the targets)."""
        theta = np.asarray(theta, dtype=float)
        data.qpos[self.hand_qpos] = theta
        if self.coupled_qpos.size:
            data.qpos[self.coupled_qpos] = self.coupled_coeff * theta[self.coupled_src]
        data.qvel[self.hand_dof] = 0.0
        if ctrl:
            # position servos: the target is the posture; current-driven motors: no current
            data.ctrl[self.hand_act] = theta if self.hand_actuation == "position" else 0.0

    def hand_theta_dot(self, data: Any) -> np.ndarray:
        """Actuated hand joint velocities (J,) (rad/s), a copy."""
        return data.qvel[self.hand_dof].copy()

    def set_arm_ctrl(self, data: Any, q_target: np.ndarray) -> None:
        """Arm servo targets (7,) (rad)."""
        data.ctrl[self.arm_act] = q_target

    def set_hand_ctrl(self, data: Any, theta_target: np.ndarray) -> None:
        """Hand servo targets (J,) (rad), in ``hand.joints`` order (position servos only)."""
        if self.hand_actuation != "position":
            raise KsError("the hand is current-driven: command it with set_hand_currents (A), not joint targets")
        data.ctrl[self.hand_act] = theta_target

    def set_hand_currents(self, data: Any, current: np.ndarray) -> np.ndarray:
        """Motor currents (J,) (A) of a current-driven hand, in ``hand.joints`` order.

        Each is clipped to its limit ``|I| <= I_max`` (the motor driver's current limit); the
        joint torque is then ``n K_m I``. Returns the currents applied (J,) (A).
        """
        if self.hand_actuation != "current":
            raise KsError("the hand has position servos: build it with hand_actuation='current' to drive currents")
        cur = np.asarray(current, dtype=float)
        if cur.shape != self.hand_act.shape or not np.all(np.isfinite(cur)):
            raise ValueError(f"expected {self.hand_act.size} finite currents, got {cur.shape}")
        applied = np.clip(cur, -self.hand_current_max, self.hand_current_max)
        data.ctrl[self.hand_act] = applied
        return applied

    def hand_currents(self, data: Any) -> np.ndarray:
        """Currents (J,) (A) the hand motors draw now (current-driven hand: the commanded ones)."""
        if self.hand_actuation != "current":
            raise KsError("the hand has position servos: its currents are torque / (n K_m), see "
                          "ks_cli.control.motor.torques_to_currents")
        return data.ctrl[self.hand_act].copy()

    def hand_torques(self, data: Any) -> np.ndarray:
        """Joint torque (N m) each hand actuator applies now, shape (J,) (MuJoCo's actuator force
        times its gear: for a current-driven motor ``n K_m I``)."""
        return data.actuator_force[self.hand_act] * self.model.actuator_gear[self.hand_act, 0]

    def site_pose(self, data: Any, site: int) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation (3, 3) of a site id (copies)."""
        return data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3).copy()

    def tcp_pose(self, data: Any) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation (3, 3) of the ``tcp`` site."""
        return self.site_pose(data, self.tcp_site)

    def pad_positions(self, data: Any) -> np.ndarray:
        """World positions (5, 3) of the pad sites."""
        return data.site_xpos[self.pad_sites].copy()

    def site_jacobian(self, data: Any, site: int | None = None) -> np.ndarray:
        """Arm Jacobian (6, 7) of a site (default ``tcp``) in the world: rows linear, angular."""
        import mujoco

        site = self.tcp_site if site is None else site
        jp = np.zeros((3, self.model.nv))
        jr = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, data, jp, jr, site)
        return np.vstack([jp[:, self.arm_dof], jr[:, self.arm_dof]])


def compile_model(xml: str) -> tuple[Any, Any]:
    """Compile MJCF text into ``(MjModel, MjData)``; a MuJoCo error becomes a `KsError`."""
    import mujoco

    try:
        model = compile_mjcf(xml)
    except ValueError as exc:
        raise KsError(f"MuJoCo rejected the generated model: {exc}") from None
    return model, mujoco.MjData(model)


def build_robot(hand: HandConfig, fragments: tuple[MjcfFragment, ...] | list[MjcfFragment] = (), *,
                arm: bool = True, timestep: float = 0.001, name_prefix: str = "",
                base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
                base_quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
                hand_actuation: str = "position",
                **assemble_kwargs: Any) -> tuple[Any, Any, RobotHandles]:
    """Assemble the robot (or, with ``arm=False``, the hand alone with its palm at ``base_pos``)
    with extra fragments, compile it and resolve its handles: ``(model, data, handles)``.

    The arm starts at `ks_cli.control.kinematics.PANDA_HOME` and the hand at its nominal posture,
    servo targets equal to the posture (``mj_forward`` applied). ``hand_actuation="current"``
    builds current-driven hand motors (module doc), their currents zero.
    """
    import mujoco

    from ks_cli.control.kinematics import PANDA_HOME
    from ks_cli.sim.mjcf import assemble

    if arm:
        robot = robot_fragment(hand, base_pos=base_pos, base_quat_wxyz=base_quat_wxyz, name_prefix=name_prefix,
                               hand_actuation=hand_actuation)
    else:
        robot = hand_fragment(hand, base_pos=base_pos, base_quat_wxyz=base_quat_wxyz, name_prefix=name_prefix,
                              hand_actuation=hand_actuation)
    xml = assemble([robot, *fragments], timestep=timestep, **assemble_kwargs)
    model, data = compile_model(xml)
    handles = RobotHandles(model, robot_layout(hand, name_prefix), arm=arm)
    if arm:
        handles.set_arm_q(data, PANDA_HOME)
    handles.set_hand_theta(data, hand.nominal)
    mujoco.mj_forward(model, data)
    return model, data, handles
