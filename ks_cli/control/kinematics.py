"""Forward kinematics of the simulated hand (link and pad frames, the pad-point Jacobian) and
the arm + mount + hand chain, numpy and numba (no MuJoCo).

The hand's links, pads and mount come from `ks_cli.control.hand_geometry` (frames and finger
order are described there), the arm's from `ks_cli.control.arm_kinematics`; the MJCF model
(`ks_cli.sim.robot`) is generated from the same numbers, so the simulation and these functions
agree to rounding (tested to < 1e-6 m). `fingertip_frames_jacobian` is the per-step pass of the
current law (`ks_cli.control.current_law`): the chains walked link by link in compiled kernels
(`_chain_poses`, `_pad_points`, `_pad_jacobian`) whose products are BLAS's gemv and gemm, as
numpy's ``@``: the numbers of the stacked numpy products they replaced (bit for bit on the locked
stack; `tests/test_step_kernels.py` holds them to round-off, docs/simulation.md "Speed of the
control step").
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ks_cli.config import HandConfig
from ks_cli.control.arm_kinematics import (  # noqa: F401  (the arm's names, re-exported for older imports)
    PANDA_DH,
    PANDA_FLANGE_D,
    PANDA_HOME,
    PANDA_LINK_MASSES,
    PANDA_LOWER,
    PANDA_TORQUE_LIMIT,
    PANDA_UPPER,
    PANDA_VELOCITY_LIMIT,
    mdh_transform,
    panda_fk,
    panda_jacobian,
)
from ks_cli.control.hand_geometry import FINGERS, HandGeometry, Link, hand_geometry  # noqa: F401  (re-exported)
from ks_cli.transforms import frame_point


def _check_theta(hand: HandConfig, theta: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (hand.n_joints,):
        raise ValueError(f"expected {hand.n_joints} hand joint angles, got shape {theta.shape}")
    return theta


def _link_frames(geom: HandGeometry, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (L, 3, 3) and origins (L, 3) of every link in the palm frame (all chains, finger
    order), joint angles applied (`_chain_poses`)."""
    c = geom.link_consts
    return _chain_poses(np.ascontiguousarray(theta, dtype=float), c.coeff, c.actuator, c.rot, c.rk, c.rk2, c.pos,
                        c.parent)


@njit(cache=True)
def _chain_poses(theta: np.ndarray, coeff: np.ndarray, actuator: np.ndarray, rot: np.ndarray, rk: np.ndarray,
                 rk2: np.ndarray, pos: np.ndarray, parent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The chains walked link by link (finger order; ``parent`` -1: the palm, whose frame is the
    identity): ``p = p_parent + R_parent @ pos``, ``R = R_parent @ (rot + sin a rot K + (1 - cos a)
    rot K^2)`` with ``a = coeff theta[actuator]`` (Rodrigues; ``rk``, ``rk2`` = rot K, rot K^2). The
    products are BLAS's gemv and gemm, as numpy's ``@``."""
    L = coeff.shape[0]
    R = np.empty((L, 3, 3))
    p = np.empty((L, 3))
    local = np.empty((3, 3))
    for link in range(L):
        a = coeff[link] * theta[actuator[link]]
        s, cm = math.sin(a), 1.0 - math.cos(a)
        for i in range(3):
            for j in range(3):
                local[i, j] = rot[link, i, j] + s * rk[link, i, j] + cm * rk2[link, i, j]
        up = parent[link]
        if up < 0:   # I @ x is x (0 + x turns a -0 offset into +0)
            for i in range(3):
                p[link, i] = pos[link, i] + 0.0
            R[link] = local
        else:
            p[link] = frame_point(p[up], R[up], pos[link])
            R[link] = np.dot(R[up], local)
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
    return _pad_points(R, p, geom.link_consts.last, geom.pad_point)


@njit(cache=True)
def _pad_points(R: np.ndarray, p: np.ndarray, last: np.ndarray, pad_point: np.ndarray) -> np.ndarray:
    """``R_last @ pad_point + p_last`` per finger (5, 3): the pad points of the chains' last links."""
    out = np.empty((last.shape[0], 3))
    for f in range(last.shape[0]):
        out[f] = frame_point(p[last[f]], R[last[f]], pad_point[f])
    return out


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
    """The pad-point Jacobian (5, 3, J) from the link frames (`_pad_jacobian`)."""
    c = geom.link_consts
    return _pad_jacobian(R, p, tips, c.axis, c.finger, c.actuator, c.coeff, n_joints)


@njit(cache=True)
def _pad_jacobian(R: np.ndarray, p: np.ndarray, tips: np.ndarray, axis: np.ndarray, finger: np.ndarray,
                  actuator: np.ndarray, coeff: np.ndarray, n_joints: int) -> np.ndarray:
    """Every link's column ``coeff (w x (tip - o))`` (``w = R axis``, the joint axis in the palm
    frame; ``o`` the link's origin), added into its finger's actuator column in link order."""
    J = np.zeros((tips.shape[0], 3, n_joints))
    for link in range(coeff.shape[0]):
        w0, w1, w2 = 0.0, 0.0, 0.0
        for j in range(3):
            w0 += R[link, 0, j] * axis[link, j]
            w1 += R[link, 1, j] * axis[link, j]
            w2 += R[link, 2, j] * axis[link, j]
        f, a, k = finger[link], actuator[link], coeff[link]
        d0, d1, d2 = tips[f, 0] - p[link, 0], tips[f, 1] - p[link, 1], tips[f, 2] - p[link, 2]
        J[f, 0, a] += k * (w1 * d2 - w2 * d1)
        J[f, 1, a] += k * (w2 * d0 - w0 * d2)
        J[f, 2, a] += k * (w0 * d1 - w1 * d0)
    return J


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
