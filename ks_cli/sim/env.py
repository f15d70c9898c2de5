"""The simulation environment of the tasks: ``reset()``, ``step(command)``, ``observe()``.

`SimEnv` builds one MuJoCo world (table, robot, a free object, a fixed receptacle, optionally a
mechanism such as the squeezable bottle) and steps it at the control rate. It knows no task
names and no policy: what it is given is a `SceneSpec` (the ground-truth layout) and what it
returns is an `Observation`, the data a real robot has:

* the joint encoders (arm and hand),
* the fingertip sensors (`ks_cli.sim.tactile.TactileArray`, noisy, delayed; their true forces from
  MuJoCo's contact sensors, `ks_cli.sim.contact_sensors`),
* the pad and palm poses *by forward kinematics of the encoders* (the robot's own model; in
  MuJoCo these equal the site poses of the measured posture: a pad's site is its sensor's frame),
* a depth cloud on request (`capture`), in which the arm and hand are visible when the camera
  renders them (the controller must cope with its own points).

Ground truth (object pose, contact forces on the object) is only read by the *monitors*
(`Monitors`), which end an episode with a typed `EpisodeFailure`: ``broken`` (a fragile
object's contact force above its break limit), ``dropped`` (the object moved more than
``drop_height`` in the hand while it should be held), ``unstable`` (a non-finite or diverging
state) and ``timeout`` (past ``max_duration``), and by `truth`, which the tasks' success tests
use after the episode. The controller never calls `truth`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.errors import KsError
from ks_cli.sim.state_readout import SensedState, StateReadout
from ks_cli.world.catalogue import ObjectSpec

#: Failure kinds of an episode (``summary.failures`` counts them).
FAILURE_KINDS = ("broken", "dropped", "slipped", "unstable", "timeout", "unreachable", "perception", "misplaced",
                 "pour")


#: Phases from the hand's opening on: contact forces there come from the object meeting its
#: receptacle (a release impact), not from the grasp (`Monitors.peak_force_release`).
RELEASE_PHASES = ("release", "retreat", "done")


class EpisodeFailure(Exception):
    """Ends an episode early: ``kind`` (one of `FAILURE_KINDS`) and a one-line reason."""

    def __init__(self, kind: str, message: str) -> None:
        if kind not in FAILURE_KINDS:
            raise ValueError(f"unknown failure kind {kind!r}")
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class SceneSpec:
    """The ground truth of one episode's world (the environment's input; not for the controller).

    object_spec / target_spec : catalogue specs (with the episode's true mass, friction, limit).
    object_pos / target_pos : (3,) body origins (world); object_yaw / target_yaw : rad.
    object_body_xml : MJCF of the object body (None: the catalogue body).
    mechanism : an object with ``fragment``, ``bind(model)``, ``step(model, data, dt)`` and
        ``state()`` (e.g. the ketchup bottle), or None.
    disturbance : (3,) N push on the held object, applied ``disturbance_delay`` s after the hold
        starts for ``disturbance_duration`` s (`--disturb`); None: no push.
    object_stiffness : relative contact stiffness of the object (1: nominal). Every contact of
        the object's geoms (with the pads, whose solref otherwise governs, and with the world)
        gets its solref time constant divided by sqrt(object_stiffness): MuJoCo's contact
        stiffness goes as 1 / timeconst^2 (`ks_cli.sim.mjcf.scale_object_stiffness`).
    """

    object_name: str
    object_spec: ObjectSpec
    object_pos: np.ndarray
    object_yaw: float
    target_name: str
    target_spec: ObjectSpec
    target_pos: np.ndarray
    target_yaw: float
    object_body_xml: str | None = None
    mechanism: Any = None
    disturbance: np.ndarray | None = None
    disturbance_delay: float = 0.0
    disturbance_duration: float = 0.25
    object_stiffness: float = 1.0
    motor_gain: tuple[float, ...] | None = None      # true / modelled torque per amp of each hand motor (J,)
    motor_friction: tuple[float, ...] | None = None  # N m of Coulomb friction on each hand joint (J,)


@dataclass(frozen=True)
class CameraSpec:
    """The episode's depth camera: intrinsics (`ks_cli.world.camera.Intrinsics`), pose (4, 4)
    camera -> world, depth noise (`ks_cli.world.camera.DepthNoise`), the noise generator's seed, and
    the image stride at which frames are cast (only every ``stride``-th pixel; the rest NaN)."""

    intrinsics: Any
    pose: np.ndarray
    noise: Any
    seed: int
    stride: int = 1


@dataclass(frozen=True)
class EnvParams:
    """Rates, limits and sensors of the environment; the phases in which the object must stay in
    the hand (``held_phases``: the drop monitor's window) and the grasping pads (indices of
    thumb, index, middle, ring, little) whose contacts the monitors judge. The fingertip sensors
    are the hand's (``hand.tactile``, the hand config's ``[tactile]``); ``tactile_noise_scale``
    multiplies their noise (a task's noise randomisation, ``[randomize] noise_scale``)."""

    timestep: float = 0.001
    control_rate: float = 500.0
    max_duration: float = 16.0
    drop_height: float = 0.03
    tactile_noise_scale: float = 1.0
    seed: int = 0
    hand_actuation: str = "position"   # or "current": DC motors, the command carries currents (A)
    held_phases: tuple[str, ...] = ()
    grasp_pads: tuple[int, ...] = (0, 1, 2, 3, 4)
    camera: CameraSpec | None = None
    robot: Any = None   # a `ks_cli.sim.robots.RobotChoice` (--robot); None: the generated robot


@dataclass
class Command:
    """One control step's command: arm joint targets (7,), hand joint targets (J,) (rad) and, for
    a current-driven hand, the motor currents (J,) (A) that are applied instead of the targets; the
    policy's phase (its name, for the monitors' held window and the failure messages) and whether
    the next observation carries a depth frame (``capture``)."""

    arm_q: np.ndarray
    hand_theta: np.ndarray
    hand_current: np.ndarray | None = None
    phase: str = ""
    capture: bool = False


@dataclass
class Observation:
    """What the robot senses at time ``t`` (module docstring)."""

    t: float
    arm_q: np.ndarray          # (7,) rad, encoders
    hand_q: np.ndarray         # (J,) rad, encoders
    hand_qdot: np.ndarray      # (J,) rad/s, encoder velocities
    tactile: np.ndarray        # (5, 3) N, pad frames [normal, t1, t2]
    pad_pos: np.ndarray        # (5, 3) m, forward kinematics of the encoders
    pad_rot: np.ndarray        # (5, 3, 3) pad frames (world), forward kinematics
    palm_pos: np.ndarray       # (3,)
    palm_rot: np.ndarray       # (3, 3)
    mechanism: dict[str, float] = field(default_factory=dict)   # e.g. {"poured_g": ...}: what a scale reads
    cloud: np.ndarray | None = None   # the depth frame's cast pixels (h, w, 3) (world, NaN holes) when one was asked for


class SimEnv:
    """One MuJoCo world stepped at the control rate (module docstring)."""

    def __init__(self, scene: SceneSpec, hand: HandConfig, params: EnvParams = EnvParams(), *,
                 base_height: float | None = None) -> None:
        try:
            import mujoco
        except Exception as exc:  # e.g. MUJOCO_GL names a GL backend this machine lacks
            raise KsError(f"cannot import mujoco ({type(exc).__name__}: {exc}); check the MUJOCO_GL "
                          "environment variable (unset it, or use egl)") from None
        from ks_cli.sim.contact_sensors import ContactSensors, add_contact_sensors
        from ks_cli.sim.mjcf import compile_mjcf
        from ks_cli.sim.robot_handles import RobotHandles
        from ks_cli.sim.robots import GENERATED, arm_limits, robot_hand_model, robot_parts
        from ks_cli.sim.tabletop import TABLE_HEIGHT, Placement, build_world_xml
        from ks_cli.sim.tactile import TactileArray
        from ks_cli.transforms import yaw_quat_wxyz

        self.scene, self.hand, self.params = scene, hand, params
        self.table_height = TABLE_HEIGHT
        self.base = np.array([0.0, 0.0, TABLE_HEIGHT if base_height is None else base_height])
        placements = [
            Placement(scene.object_name, scene.object_spec, scene.object_pos, yaw_quat_wxyz(scene.object_yaw),
                      free=True, body_xml=scene.object_body_xml),
            Placement(scene.target_name, scene.target_spec, scene.target_pos, yaw_quat_wxyz(scene.target_yaw),
                      free=False),
        ]
        self.placements = placements
        self.robot = params.robot or GENERATED
        robot_frag, layout, self.arm_home = robot_parts(self.robot, hand, base_pos=tuple(self.base),
                                                        hand_actuation=params.hand_actuation)
        frags = [robot_frag]
        mech = scene.mechanism
        if mech is not None and getattr(mech, "fragment", None) is not None:
            frags.append(mech.fragment)
        xml = build_world_xml(placements, frags, timestep=params.timestep)
        try:
            self.model = compile_mjcf(xml, extra=lambda spec, model: add_contact_sensors(
                spec, model, list(layout.pad_geoms), scene.object_name))
        except ValueError as exc:  # a config that yields an invalid model
            raise KsError(f"cannot build the simulation model ({exc})") from None
        self.data = mujoco.MjData(self.model)
        self._mj_step = mujoco.mj_step
        if mech is not None:
            mech.bind(self.model)
        self.h = RobotHandles(self.model, layout)
        self.readout = StateReadout(self.data, self.h)
        self.obj_body = self.model.body(scene.object_name).id
        self.obj_geom = int(np.flatnonzero(np.asarray(self.model.geom_bodyid) == self.obj_body)[0])
        if scene.motor_gain is not None or scene.motor_friction is not None:
            self._mismatch_motors(scene)
        if scene.object_stiffness != 1.0:
            from ks_cli.sim.mjcf import scale_object_stiffness

            scale_object_stiffness(self.model, self.obj_body, scene.object_stiffness, params.timestep)
        self.sensors = ContactSensors(self.model, len(self.h.pad_geoms))
        sensor = hand.tactile.with_noise_scale(params.tactile_noise_scale)
        self.tactile = TactileArray(self.model, self.h.pad_geoms, sensor, seed=int(params.seed) % (2 ** 31))
        self.n_sub = max(1, int(round(1.0 / (params.control_rate * params.timestep))))
        self.dt = self.n_sub * params.timestep
        from ks_cli.sim.arm_model import ArmModel

        self.arm_model = ArmModel(self.model, self.h)   # the robot's own kinematic model (the policy's)
        self.arm_lower, self.arm_upper = arm_limits(self.robot, self.model, self.h)
        self.hand_model = robot_hand_model(self.robot, hand, self.model, self.h)   # the controller's, of its hand
        self.steps = 0
        self.push_time = 0.0   # s the push on the held object was on (a scene with a disturbance)
        self.physics_time = 0.0   # s in the control steps' mj_step (wall clock)
        self.settle_physics = 0.0   # s in the settling mj_step of `reset`
        self.step_time = 0.0   # s in step() but its depth frames: physics, sensing, monitors
        self.truth_at_reset: dict[str, Any] = {}
        from ks_cli.sim.monitors import Monitors

        self.monitors = Monitors(self)
        self.camera = None
        self.capture_time = 0.0
        if params.camera is not None:
            from ks_cli.sim.camera import DepthCamera

            c = params.camera
            self.camera = DepthCamera(self.model, c.intrinsics, c.pose, c.noise, seed=c.seed)
        self._last_reading = np.zeros((5, 3))
        self._pad_slots = {int(g): k for k, g in enumerate(np.asarray(self.h.pad_geoms).tolist())}   # geom -> pad
        self._grasp_pads = np.asarray(params.grasp_pads, dtype=int)

    # ------------------------------------------------------------------ episode
    def reset(self, arm_q: np.ndarray, hand_theta: np.ndarray, settle_time: float = 0.0) -> Observation:
        """Put the robot at ``arm_q`` / ``hand_theta`` and let the world settle for ``settle_time`` s;
        the observation carries a depth frame when the environment has a camera."""
        import mujoco

        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self.h.set_arm_q(d, arm_q)
        self.h.set_hand_theta(d, hand_theta)
        mujoco.mj_forward(m, d)
        n = int(round(settle_time / self.params.timestep))
        if n:
            t0 = time.perf_counter()
            mujoco.mj_step(m, d, n)   # n steps in one call (the same steps as n calls)
            self.settle_physics += time.perf_counter() - t0
        self.monitors.check_state()
        obs = self._sense(self.sensors.pads(d)[0])
        if self.camera is not None:
            obs.cloud = self.frame()
        self.truth_at_reset = self.truth()   # the perception-error metrics compare against the layout
        return obs

    def step(self, cmd: Command) -> Observation:
        """Apply ``cmd`` for one control period, run the monitors, return the new observation (with
        a depth frame of the new state when ``cmd.capture``)."""
        t_step = time.perf_counter()
        m, d = self.model, self.data
        phase = cmd.phase
        self.monitors.expect_held(phase in self.params.held_phases, self._grasp_pads)
        self.h.set_arm_ctrl(d, cmd.arm_q)
        if self.params.hand_actuation == "current":
            self.h.set_hand_currents(d, cmd.hand_current)
        else:
            self.h.set_hand_ctrl(d, cmd.hand_theta)
        if self.scene.disturbance is not None:
            self._disturb()
        t0 = time.perf_counter()
        self._mj_step(m, d, self.n_sub)   # the command is held over the control period
        self.physics_time += time.perf_counter() - t0
        mech = self.scene.mechanism
        if mech is not None:
            mech.step(m, d, self.dt)
        self.steps += 1
        if self.steps % 5 == 0:
            self.monitors.check_state()
        pads = self.sensors.pads(d)   # MuJoCo's contact sensors: the pads' net forces, points, counts
        if self.steps % 2 == 0:
            self.monitors.check_contacts(phase, pads, self.sensors.pair_force(d))
        if d.time > self.params.max_duration:
            raise EpisodeFailure("timeout", f"episode exceeded max_duration {self.params.max_duration:g} s")
        obs = self._sense(pads[0])
        self.step_time += time.perf_counter() - t_step
        if cmd.capture:
            if self.camera is None:
                raise KsError("the command asks for a depth frame, but the environment has no camera")
            obs.cloud = self.frame()   # last: its forward pass leaves the sensed quantities of this step alone
        return obs

    def _sense(self, pad_forces: np.ndarray) -> Observation:
        """The observation of the state now, the fingertip sensors advanced with the pads' true forces
        (P, 3) (world) at this state."""
        state = self.readout.read()   # encoders and forward kinematics (the pads' frames: the sensors')
        self._last_reading = self.tactile.update(float(self.data.time), pad_forces, state.pad_rot)
        return self._observation(state, self._last_reading)   # the sensor's new copy: this observation's alone

    def observe(self) -> Observation:
        """What the robot senses now (the sensors' held sample, the state read out now)."""
        return self._observation(self.readout.read(), self._last_reading.copy())

    def _observation(self, st: SensedState, tactile: np.ndarray) -> Observation:
        mech = self.scene.mechanism
        return Observation(t=float(self.data.time), arm_q=st.arm_q, hand_q=st.hand_q, hand_qdot=st.hand_qdot,
                           tactile=tactile, pad_pos=st.pad_pos, pad_rot=st.pad_rot, palm_pos=st.palm_pos,
                           palm_rot=st.palm_rot, mechanism=mech.state() if mech is not None else {})

    # ------------------------------------------------------------------ sensing and truth
    def frame(self) -> np.ndarray:
        """The camera's depth frame of the current state: the cast pixels, every ``stride``-th per image
        axis (`ks_cli.sim.camera.DepthCamera.organised_points`: (ceil(H / stride), ceil(W / stride), 3),
        world frame, NaN where the sensor returns nothing)."""
        t0 = time.perf_counter()
        out = self.capture(self.camera, organised=True, stride=self.params.camera.stride)
        self.capture_time += time.perf_counter() - t0
        return out

    def capture(self, camera: Any, organised: bool = False, stride: int = 1) -> np.ndarray:
        """A depth cloud of the current state (world frame): (N, 3) valid points, or with
        ``organised`` the grid of the pixels cast at ``stride`` (every ``stride``-th per image axis),
        NaN where the sensor returns nothing (perception's camera-rate input, `frame`)."""
        import mujoco

        mujoco.mj_forward(self.model, self.data)
        if organised:
            return camera.organised_points(self.data, stride)
        points, _ = camera.capture(self.data)
        return points

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The object's true position (3,) and orientation (4,) (w, x, y, z): for the plots only."""
        d = self.data
        return d.xpos[self.obj_body].copy(), d.xquat[self.obj_body].copy()

    def truth(self) -> dict[str, Any]:
        """Ground truth for the success tests after the episode (never for the controller)."""
        d = self.data
        mech = self.scene.mechanism
        return {"object_pos": d.xpos[self.obj_body].copy(), "object_bottom": _lowest_point(self.model, d, self.obj_geom),
                "mechanism": mech.state() if mech is not None else {}}

    def _mismatch_motors(self, scene: SceneSpec) -> None:
        """Motors that differ from their model (the motor_mismatch study condition): each hand motor's true
        torque per amp is ``gain x`` the modelled one, and its joint has a Coulomb friction torque. The
        handles keep the modelled torque per amp (what the controller knows)."""
        h = self.h
        if self.params.hand_actuation != "current":
            raise KsError("motor mismatch needs current-driven hand motors (hand_actuation = 'current')")
        if scene.motor_gain is not None:
            gain = np.asarray(scene.motor_gain, dtype=float)
            if gain.shape != h.hand_act.shape or not (gain > 0).all():
                raise ValueError(f"motor_gain: expected {h.hand_act.size} positive factors, got {gain}")
            self.model.actuator_gear[h.hand_act, 0] *= gain
        if scene.motor_friction is not None:
            fr = np.asarray(scene.motor_friction, dtype=float)
            if fr.shape != h.hand_dof.shape or (fr < 0).any():
                raise ValueError(f"motor_friction: expected {h.hand_dof.size} torques >= 0, got {fr}")
            self.model.dof_frictionloss[h.hand_dof] += fr

    def _disturb(self) -> None:
        sc, mon = self.scene, self.monitors
        if not mon.holding or mon.hold_started is None:
            return
        t0 = mon.hold_started + sc.disturbance_delay
        on = t0 <= self.data.time < t0 + sc.disturbance_duration
        self.data.xfrc_applied[self.obj_body, :3] = sc.disturbance if on else 0.0
        if on:
            self.push_time += self.dt


def _lowest_point(model: Any, data: Any, g: int) -> float:
    """Lowest world z (m) of an ellipsoid / sphere / other geom (its support height)."""
    R = data.geom_xmat[g].reshape(3, 3)
    size = model.geom_size[g]
    if int(model.geom_type[g]) == 4:      # ellipsoid: support function along -z
        return float(data.geom_xpos[g][2] - np.sqrt(np.sum((R[2, :] * size) ** 2)))
    return float(data.geom_xpos[g][2] - size[0])
