"""The robot in a compiled MuJoCo model: name -> index handles, and the one-call builder.

`RobotHandles` resolves a `ks_cli.sim.robot.RobotLayout` to index arrays of a compiled
``mujoco.MjModel`` for fast access every control step (joint read/write, hand currents or servo
targets, pad and site poses, Jacobians); `build_robot` assembles the generated robot (or the
hand alone) with extra fragments, compiles it and resolves its handles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numba import njit

from ks_cli.config import HandConfig
from ks_cli.errors import KsError
from ks_cli.sim.mjcf import MjcfFragment, compile_mjcf
from ks_cli.sim.robot import RobotLayout, hand_fragment, robot_fragment, robot_layout
from ks_cli.sim.rows import as_rows


@dataclass(frozen=True)
class HandleRows:
    """`RobotHandles`' index arrays of the control step's reads and writes, each as `as_rows` gives it."""

    arm_qpos: slice | np.ndarray
    arm_dof: slice | np.ndarray
    arm_act: slice | np.ndarray
    hand_qpos: slice | np.ndarray
    hand_dof: slice | np.ndarray
    hand_act: slice | np.ndarray
    pad_geoms: slice | np.ndarray
    pad_sites: slice | np.ndarray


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
    rows : `HandleRows`, the per-step index arrays as slices where they can be.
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
    rows: HandleRows = field(init=False)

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
        self.rows = HandleRows(*(as_rows(getattr(self, f.name)) for f in fields(HandleRows)))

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
        data.ctrl[self.rows.arm_act] = q_target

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
        applied = np.empty(self.hand_act.size)
        if cur.shape != self.hand_act.shape or not _clip_currents(cur, self.hand_current_max, applied,
                                                                   data.ctrl, self.hand_act):
            raise ValueError(f"expected {self.hand_act.size} finite currents, got {cur.shape}")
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


@njit(cache=True)
def _clip_currents(current: np.ndarray, limit: np.ndarray, out: np.ndarray, ctrl: np.ndarray,
                   actuators: np.ndarray) -> bool:
    """``out = clip(current, -limit, limit)`` (J,), also written to ``ctrl[actuators]`` (the data's
    controls); False, with nothing written to ``ctrl``, when a current is not finite."""
    for j in range(current.shape[0]):
        c = current[j]
        if not math.isfinite(c):
            return False
        out[j] = min(max(c, -limit[j]), limit[j])
    for j in range(current.shape[0]):
        ctrl[actuators[j]] = out[j]
    return True


def compile_model(xml: str, extra: Any = None) -> tuple[Any, Any]:
    """Compile MJCF text into ``(MjModel, MjData)`` (``extra``: `ks_cli.sim.mjcf.compile_mjcf`'s); a
    MuJoCo error becomes a `KsError`."""
    import mujoco

    try:
        model = compile_mjcf(xml, extra)
    except ValueError as exc:
        raise KsError(f"MuJoCo rejected the generated model: {exc}") from None
    return model, mujoco.MjData(model)


def build_robot(hand: HandConfig, fragments: tuple[MjcfFragment, ...] | list[MjcfFragment] = (), *,
                arm: bool = True, timestep: float = 0.001, name_prefix: str = "",
                base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
                base_quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
                hand_actuation: str = "position", sensed_object: str | None = None,
                **assemble_kwargs: Any) -> tuple[Any, Any, RobotHandles]:
    """Assemble the robot (or, with ``arm=False``, the hand alone with its palm at ``base_pos``)
    with extra fragments and the pads' contact sensors (`ks_cli.sim.contact_sensors`), compile it
    and resolve its handles: ``(model, data, handles)``.

    The arm starts at `ks_cli.control.arm_kinematics.PANDA_HOME` and the hand at its nominal posture,
    servo targets equal to the posture (``mj_forward`` applied). ``hand_actuation="current"``
    builds current-driven hand motors (module doc), their currents zero. ``sensed_object``: the body
    of a fragment's object whose contact forces the pair sensors measure (the breakage monitor's).
    """
    import mujoco

    from ks_cli.control.arm_kinematics import PANDA_HOME
    from ks_cli.sim.mjcf import assemble

    if arm:
        robot = robot_fragment(hand, base_pos=base_pos, base_quat_wxyz=base_quat_wxyz, name_prefix=name_prefix,
                               hand_actuation=hand_actuation)
    else:
        robot = hand_fragment(hand, base_pos=base_pos, base_quat_wxyz=base_quat_wxyz, name_prefix=name_prefix,
                              hand_actuation=hand_actuation)
    from ks_cli.sim.contact_sensors import add_contact_sensors

    xml = assemble([robot, *fragments], timestep=timestep, **assemble_kwargs)
    layout = robot_layout(hand, name_prefix)
    model, data = compile_model(xml, lambda spec, m: add_contact_sensors(spec, m, list(layout.pad_geoms), sensed_object))
    handles = RobotHandles(model, layout, arm=arm)
    if arm:
        handles.set_arm_q(data, PANDA_HOME)
    handles.set_hand_theta(data, hand.nominal)
    mujoco.mj_forward(model, data)
    return model, data, handles
