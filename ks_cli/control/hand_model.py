"""The controller's own model of the hand: one interface, two implementations.

Everything the controller computes from the hand's kinematics goes through a `HandModel`: the
pad points and pad normals of the Eq. 7 mapping, the pad frames and the pad-point Jacobian of the
current law (``f_c = J_h K_m I``), the link segments of the table clearance and of the robot mask
in a depth cloud, the palm box. All in the *palm frame* (x across the palm towards the thumb, y
along the fingers, z the palm normal), at the actuated joint angles ``theta`` (J,) in the hand
config's order (coupled joints follow their coupling).

* `GeneratedHandModel`: the generated hand of ``hand.toml`` (`ks_cli.control.hand_geometry`,
  `ks_cli.control.kinematics`: the numbers the generated MJCF is built from), bit for bit the
  functions the controller used before this interface.
* `ks_cli.control.hand_tree.TreeHandModel`: any hand, from the kinematic tree of its compiled
  MuJoCo model (arrays extracted by `ks_cli.sim.hand_extract`, evaluated here in numpy).

Both are tested against each other on the generated hand (tests/test_hand_model.py).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ks_cli.config import HandConfig


class HandModel(Protocol):
    """What the controller needs of the hand's kinematics (module docstring). Shapes: pads (5, ...)
    in the finger order thumb, index, middle, ring, little; J actuated joints."""

    name: str
    n_joints: int
    palm_half_size: np.ndarray                 # (3,) m, the palm box about the palm frame's origin
    finger_actuators: list[np.ndarray]         # per finger, the actuator indices that move its pad

    def tip_positions(self, theta: np.ndarray) -> np.ndarray: ...          # (5, 3) m
    def tip_normals(self, theta: np.ndarray) -> np.ndarray: ...            # (5, 3) outward pad normals
    def tip_frames(self, theta: np.ndarray) -> np.ndarray: ...             # (5, 4, 4) pad frames
    def tip_jacobian(self, theta: np.ndarray) -> np.ndarray: ...           # (5, 3, J) m/rad
    def tip_frames_jacobian(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...
    def link_segments(self, theta: np.ndarray) -> list[tuple[np.ndarray, float]]: ...   # [(ends (2, 3), radius)]


class GeneratedHandModel:
    """`HandModel` of the generated hand (module docstring): ``hand.toml``'s geometry."""

    def __init__(self, hand: HandConfig) -> None:
        from ks_cli.control.hand_geometry import hand_geometry
        from ks_cli.control.motor import finger_actuators

        self.hand = hand
        self.geom = hand_geometry(hand)
        self.name = hand.name
        self.n_joints = hand.n_joints
        self.palm_half_size = np.asarray(self.geom.palm_half_size, dtype=float)
        self.finger_actuators = finger_actuators(hand)

    def tip_positions(self, theta: np.ndarray) -> np.ndarray:
        from ks_cli.control.kinematics import fingertip_positions

        return np.asarray(fingertip_positions(self.hand, theta, self.geom), dtype=float)

    def tip_normals(self, theta: np.ndarray) -> np.ndarray:
        return np.asarray(self.tip_frames(theta)[:, :3, 2], dtype=float)

    def tip_frames(self, theta: np.ndarray) -> np.ndarray:
        from ks_cli.control.kinematics import fingertip_frames

        return fingertip_frames(self.hand, theta, self.geom)

    def tip_jacobian(self, theta: np.ndarray) -> np.ndarray:
        from ks_cli.control.kinematics import fingertip_jacobian

        return fingertip_jacobian(self.hand, theta, self.geom)

    def tip_frames_jacobian(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from ks_cli.control.kinematics import fingertip_frames_jacobian

        return fingertip_frames_jacobian(self.hand, theta, self.geom)

    def link_segments(self, theta: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Each link capsule's axis ends (2, 3) and radius, palm frame."""
        from ks_cli.control.kinematics import hand_link_frames

        frames = hand_link_frames(self.hand, theta, self.geom)
        out = []
        for chain in self.geom.chains:
            for link in chain:
                Tl = frames[link.name]
                out.append((link.capsule @ Tl[:3, :3].T + Tl[:3, 3], float(link.radius)))
        return out


def grasp_actuators(model: HandModel, fingers: np.ndarray) -> np.ndarray:
    """The actuators (sorted, each once) that move the pads of ``fingers`` (finger indices)."""
    return np.array(sorted({int(a) for f in fingers for a in model.finger_actuators[int(f)]}), dtype=int)


def grasp_centre(model: HandModel, theta: np.ndarray) -> np.ndarray:
    """The TCP (3,) in the palm frame: midway between the thumb pad and the mean of the index and
    middle pads at ``theta`` (the generated robot's ``tcp`` site at the nominal posture)."""
    p = model.tip_positions(theta)
    return 0.5 * (p[0] + 0.5 * (p[1] + p[2]))
