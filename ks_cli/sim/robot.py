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

All names carry ``name_prefix``; `RobotLayout` lists them and `ks_cli.sim.robot_handles.RobotHandles`
resolves them to index arrays of a compiled ``mujoco.MjModel`` (`ks_cli.sim.robot_handles.build_robot`
assembles, compiles and resolves in one call). A user's own robot MJCF comes in through
`ks_cli.sim.robot_import.robot_fragment_from_file`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.control.arm_kinematics import (
    PANDA_DH,
    PANDA_FLANGE_D,
    PANDA_LINK_MASSES,
    PANDA_LOWER,
    PANDA_TORQUE_LIMIT,
    PANDA_UPPER,
)
from ks_cli.control.hand_geometry import FINGERS, HandGeometry, hand_geometry
from ks_cli.control.kinematics import tcp_in_palm
from ks_cli.errors import KsError
from ks_cli.sim.mjcf import MjcfFragment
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
