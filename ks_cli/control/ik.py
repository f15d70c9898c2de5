"""Damped least-squares differential inverse kinematics with joint limits (the arm's motions).

One step maps a Cartesian pose error of the tool frame to a joint update::

    dq = J^T (J J^T + lambda^2 I)^-1 [k_p e_p; k_o e_o]

(Nakamura-Hanafusa / Wampler damped least squares), with a null-space pull toward a rest
posture, the step clipped to a maximum joint speed and the result clipped to the joint limits;
joints pushed against a limit are frozen and the step re-solved without them (so that the other
joints take over the motion). The Jacobian comes from the caller (MuJoCo's ``mj_jacSite`` in the
simulation, `ks_cli.control.arm_kinematics.panda_jacobian` elsewhere), so the function is pure.

Orientation errors are rotation vectors (axis * angle) of ``R_target R^T``, so that a 180 degree
turn (pouring) is reached by a sequence of intermediate targets (`slerp_quat`) rather than one
singular step.
"""

from __future__ import annotations

import math

import numpy as np

from ks_cli.control.fast_numpy import solve

_EYE = {m: np.eye(m) for m in range(1, 7)}


def vec_norm(v: np.ndarray) -> float:
    """``np.linalg.norm`` of a vector, the same number (``sqrt(v . v)``) without its overhead."""
    return math.sqrt(float(v.dot(v)))


def rotation_error(R_current: np.ndarray, R_target: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of ``R_target R_current^T`` (world frame), angle in [0, pi]."""
    Re = np.asarray(R_target) @ np.asarray(R_current).T
    r = Re.tolist()   # Python floats: numpy's scalar arithmetic without its per-element cost
    # the trace as numpy sums a 3-element diagonal: ((a00 + a11) + a22)
    cos = min(max(((r[0][0] + r[1][1]) + r[2][2] - 1.0) / 2.0, -1.0), 1.0)
    angle = np.arccos(cos)   # numpy's arccos (not math.acos: their last bits differ)
    v = np.array([r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]])
    if angle < 1e-9:
        return 0.5 * v
    if np.pi - angle < 1e-6:  # axis from the symmetric part
        M = (Re + np.eye(3)) / 2.0
        axis = M[:, int(np.argmax(np.diag(M)))]
        return angle * axis / np.linalg.norm(axis)
    return angle * v / (2.0 * math.sin(angle))


def slerp_quat(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions (w, x, y, z) at ``u`` in [0, 1]."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    q0, q1 = q0 / vec_norm(q0), q1 / vec_norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + u * (q1 - q0)
        return q / vec_norm(q)
    th = np.arccos(d)
    return (math.sin((1 - u) * th) * q0 + math.sin(u * th) * q1) / math.sin(th)


def dls_step(
    J: np.ndarray,
    error: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    damping: float = 0.05,
    q_rest: np.ndarray | None = None,
    null_gain: float = 0.0,
    max_step: float | None = None,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """One damped least-squares IK step with joint limits.

    Parameters
    ----------
    J : array, shape (m, n)
        Task Jacobian (m = 3 for position only, 6 for ``[position; orientation]``).
    error : array, shape (m,)
        Desired task-space displacement this step (already scaled by the gains).
    q : array, shape (n,)
        Current joint positions (rad).
    lower, upper : arrays, shape (n,)
        Joint limits (rad).
    damping : float
        The damping ``lambda`` (units of the task error); larger = smoother near singularities.
    q_rest, null_gain : optional
        Null-space pull ``null_gain (q_rest - q)`` projected with ``I - J^+ J``.
    max_step : float, optional
        Maximum absolute joint change (rad) of this step.
    weights : array, shape (m,), optional
        Task-space weights (e.g. orientation rows weighted less than position rows).

    Returns
    -------
    q_new : array, shape (n,)
        ``q + dq`` within the joint limits.
    """
    J = np.asarray(J, dtype=float)
    err = np.asarray(error, dtype=float)
    q = np.asarray(q, dtype=float)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        J = J * w[:, None]
        err = err * w
    m, n = J.shape
    q_rest_a = None if (q_rest is None or null_gain <= 0.0) else np.asarray(q_rest, dtype=float)
    eye_m = _EYE[m] if m in _EYE else np.eye(m)
    # fast path (every joint free), the same arithmetic as the loop below
    dq0 = np.zeros(n) if q_rest_a is None else null_gain * (q_rest_a - q)
    dq = dq0 + J.T @ solve(J @ J.T + damping ** 2 * eye_m, err - J @ dq0)
    if max_step is not None and n:
        peak = max(map(abs, dq.tolist()))   # np.abs(dq).max() (exact either way)
        if peak > max_step:
            dq *= max_step / peak
    q_new = q + dq
    if all(lo <= x <= hi for lo, x, hi in zip(lower.tolist(), q_new.tolist(), upper.tolist())):
        return q_new   # (comparisons are exact: the same test as the numpy one)
    active = np.ones(n, dtype=bool)
    dq = np.zeros(n)
    for _ in range(4):
        # dq = J+ e + (I - J+ J) dq0 with the damped pseudo-inverse J+ = J^T (J J^T + lambda^2 I)^-1,
        # folded into one solve: dq = dq0 + J+ (e - J dq0)
        Ja = J[:, active]
        dq0 = np.zeros(Ja.shape[1]) if q_rest_a is None else null_gain * (q_rest_a[active] - q[active])
        dqa = dq0 + Ja.T @ solve(Ja @ Ja.T + damping ** 2 * np.eye(m), err - Ja @ dq0)
        dq = np.zeros(n)
        dq[active] = dqa
        if max_step is not None:
            peak = float(np.max(np.abs(dq))) if n else 0.0
            if peak > max_step:
                dq *= max_step / peak
        q_new = q + dq
        # joints that would cross a limit are frozen and the step re-solved without them
        blocked = active & (((q_new < lower) & (dq < 0)) | ((q_new > upper) & (dq > 0)))
        if not np.any(blocked):
            break
        active &= ~blocked
        if not np.any(active):
            break
    return np.clip(q + dq, lower, upper)


def pose_error(p: np.ndarray, R: np.ndarray, p_target: np.ndarray, R_target: np.ndarray | None,
               k_pos: float = 1.0, k_rot: float = 1.0, max_pos: float | None = None,
               max_rot: float | None = None) -> np.ndarray:
    """Stacked error ``[k_pos (p* - p); k_rot rot(R* R^T)]`` (6,) or (3,) without orientation.

    ``max_pos`` (m) and ``max_rot`` (rad) cap the norm of each part before the gain (a
    Cartesian speed limit that keeps DLS steps small).
    """
    ep = np.asarray(p_target, dtype=float) - np.asarray(p, dtype=float)
    if max_pos is not None:
        nrm = vec_norm(ep)
        if nrm > max_pos:
            ep = ep * (max_pos / nrm)
    if R_target is None:
        return k_pos * ep
    er = rotation_error(R, R_target)
    if max_rot is not None:
        nrm = vec_norm(er)
        if nrm > max_rot:
            er = er * (max_rot / nrm)
    return np.concatenate([k_pos * ep, k_rot * er])


def solve_ik(
    fk_jac,
    q0: np.ndarray,
    p_target: np.ndarray,
    R_target: np.ndarray | None,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    iters: int = 200,
    tol_pos: float = 1e-4,
    tol_rot: float = 1e-3,
    damping: float = 0.05,
    q_rest: np.ndarray | None = None,
    null_gain: float = 0.1,
) -> tuple[np.ndarray, bool]:
    """Iterate `dls_step` to a pose.

    Parameters
    ----------
    fk_jac : callable ``q -> (p (3,), R (3, 3), J (6, n))``
        Tool position, orientation and the geometric Jacobian ``[J_v; J_w]``.
    Returns
    -------
    (q, converged)
    """
    q = np.clip(np.asarray(q0, dtype=float), lower, upper)
    for _ in range(iters):
        p, R, J = fk_jac(q)
        err = pose_error(p, R, p_target, R_target, max_pos=0.05, max_rot=0.3)
        ep = np.linalg.norm(err[:3])
        er = np.linalg.norm(err[3:]) if R_target is not None else 0.0
        if ep < tol_pos and er < tol_rot:
            return q, True
        Jt = J if R_target is not None else J[:3]
        q = dls_step(Jt, err, q, lower, upper, damping=damping, q_rest=q_rest, null_gain=null_gain,
                     max_step=0.2)
    p, R, _ = fk_jac(q)
    err = pose_error(p, R, p_target, R_target)
    ok = np.linalg.norm(err[:3]) < 10 * tol_pos and (R_target is None or np.linalg.norm(err[3:]) < 10 * tol_rot)
    return q, bool(ok)
