"""Damped least-squares differential inverse kinematics with joint limits (the arm's motions).

One step maps a Cartesian pose error of the tool frame to a joint update::

    dq = J^T (J J^T + lambda^2 I)^-1 [k_p e_p; k_o e_o]

(Nakamura-Hanafusa / Wampler damped least squares), with a null-space pull toward a rest
posture, the step clipped to a maximum joint speed and the result clipped to the joint limits;
joints pushed against a limit are frozen and the step re-solved without them (so that the other
joints take over the motion). The Jacobian comes from the caller (the robot's kinematic model,
`ks_cli.sim.arm_model`, or `ks_cli.control.arm_kinematics.panda_jacobian`), so the functions are pure.

Orientation errors are rotation vectors (axis * angle) of ``R_target R^T``, so that a 180 degree
turn (pouring) is reached by a sequence of intermediate targets (`slerp_quat`) rather than one
singular step.

The kernels are compiled (numba, ``cache=True``): the control step calls them 500 times a
second, and their small dense systems (6 x 6) cost more in numpy's call overhead than in
arithmetic. ``tests/test_control_ik.py`` checks them against numpy references.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def vec_norm(v: np.ndarray) -> float:
    """Euclidean norm of a vector."""
    s = 0.0
    for x in v:
        s += x * x
    return math.sqrt(s)


@njit(cache=True)
def rotation_error(R_current: np.ndarray, R_target: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of ``R_target R_current^T`` (world frame), angle in [0, pi]."""
    Re = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Re[i, j] = R_target[i, 0] * R_current[j, 0] + R_target[i, 1] * R_current[j, 1] + R_target[i, 2] * R_current[j, 2]
    cos = min(max((Re[0, 0] + Re[1, 1] + Re[2, 2] - 1.0) / 2.0, -1.0), 1.0)
    angle = math.acos(cos)
    out = np.empty(3)
    out[0], out[1], out[2] = Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]
    if angle < 1e-9:
        for i in range(3):
            out[i] *= 0.5
        return out
    if math.pi - angle < 1e-6:   # axis from the symmetric part (R_e + I) / 2: its largest diagonal's column
        k = 0
        for i in range(1, 3):
            if Re[i, i] > Re[k, k]:
                k = i
        nrm = 0.0
        for i in range(3):
            out[i] = (Re[i, k] + (1.0 if i == k else 0.0)) / 2.0
            nrm += out[i] * out[i]
        nrm = math.sqrt(nrm)
        for i in range(3):
            out[i] *= angle / nrm
        return out
    f = angle / (2.0 * math.sin(angle))
    for i in range(3):
        out[i] *= f
    return out


@njit(cache=True)
def slerp_quat(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions (w, x, y, z) at ``u`` in [0, 1]."""
    a = q0 / vec_norm(q0)
    b = q1 / vec_norm(q1)
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + u * (b - a)
        return q / vec_norm(q)
    th = math.acos(d)
    return (math.sin((1 - u) * th) * a + math.sin(u * th) * b) / math.sin(th)


@njit(cache=True)
def _spd_solve(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``M x = b`` for a symmetric positive definite M (m, m) by Cholesky (in place on copies)."""
    m = M.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, m):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    y = np.empty(m)
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    x = np.empty(m)
    for i in range(m - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, m):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x


@njit(cache=True)
def _dls_active(J: np.ndarray, err: np.ndarray, q: np.ndarray, active: np.ndarray, damping: float,
                q_rest: np.ndarray, null_gain: float) -> np.ndarray:
    """``dq = dq0 + Ja^T (Ja Ja^T + lambda^2 I)^-1 (e - Ja dq0)`` over the active joints (0 elsewhere),
    ``dq0 = null_gain (q_rest - q)`` the null-space pull."""
    m, n = J.shape
    dq0 = np.zeros(n)
    if null_gain > 0.0:
        for j in range(n):
            if active[j]:
                dq0[j] = null_gain * (q_rest[j] - q[j])
    M = np.zeros((m, m))
    r = err.copy()
    for i in range(m):
        for j in range(n):
            if active[j]:
                r[i] -= J[i, j] * dq0[j]
        for k in range(i + 1):
            s = 0.0
            for j in range(n):
                if active[j]:
                    s += J[i, j] * J[k, j]
            M[i, k] = s
            M[k, i] = s
        M[i, i] += damping * damping
    x = _spd_solve(M, r)
    dq = np.zeros(n)
    for j in range(n):
        if active[j]:
            s = dq0[j]
            for i in range(m):
                s += J[i, j] * x[i]
            dq[j] = s
    return dq


@njit(cache=True)
def _dls_step(J: np.ndarray, err: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, damping: float,
              q_rest: np.ndarray, null_gain: float, max_step: float) -> np.ndarray:
    n = J.shape[1]
    active = np.ones(n, dtype=np.bool_)
    dq = np.zeros(n)
    for _ in range(4):
        dq = _dls_active(J, err, q, active, damping, q_rest, null_gain)
        peak = 0.0
        for j in range(n):
            peak = max(peak, abs(dq[j]))
        if max_step > 0.0 and peak > max_step:
            for j in range(n):
                dq[j] *= max_step / peak
        # joints that would cross a limit are frozen and the step re-solved without them
        blocked, left = False, False
        for j in range(n):
            x = q[j] + dq[j]
            if active[j] and ((x < lower[j] and dq[j] < 0) or (x > upper[j] and dq[j] > 0)):
                active[j] = False
                blocked = True
            left = left or active[j]
        if not blocked or not left:
            break
    out = np.empty(n)
    for j in range(n):
        out[j] = min(max(q[j] + dq[j], lower[j]), upper[j])
    return out


def dls_step(J: np.ndarray, error: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, *,
             damping: float = 0.05, q_rest: np.ndarray | None = None, null_gain: float = 0.0,
             max_step: float | None = None, weights: np.ndarray | None = None) -> np.ndarray:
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
        ``q + dq`` within the joint limits (the limit-blocked joints frozen, up to 4 re-solves).
    """
    J = np.ascontiguousarray(J, dtype=float)
    err = np.asarray(error, dtype=float)
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        J = J * w[:, None]
        err = err * w
    q = np.asarray(q, dtype=float)
    rest = q if q_rest is None or null_gain <= 0.0 else np.asarray(q_rest, dtype=float)
    return _dls_step(J, err, q, np.asarray(lower, dtype=float), np.asarray(upper, dtype=float), float(damping), rest,
                     float(null_gain) if q_rest is not None else 0.0, -1.0 if max_step is None else float(max_step))


@njit(cache=True)
def capped_pose_error(p: np.ndarray, R: np.ndarray, p_target: np.ndarray, R_target: np.ndarray, max_pos: float,
                      max_rot: float, err: np.ndarray) -> tuple[float, float]:
    """The pose error ``[p* - p; rot(R* R^T)]`` into ``err`` (6,), each part scaled down to the norm
    ``max_pos`` (m) / ``max_rot`` (rad) when longer (``inf``: no cap). Returns the uncapped norms
    ``(|e_p|, |e_o|)``. The one form of `pose_error`, `tracking_step` and `ik_iteration`."""
    er = rotation_error(R, R_target)
    d0, d1, d2 = p_target[0] - p[0], p_target[1] - p[1], p_target[2] - p[2]
    ep_n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    er_n = math.sqrt(er[0] * er[0] + er[1] * er[1] + er[2] * er[2])
    sp = max_pos / ep_n if ep_n > max_pos else 1.0
    so = max_rot / er_n if er_n > max_rot else 1.0
    err[0], err[1], err[2] = d0 * sp, d1 * sp, d2 * sp
    for i in range(3):
        err[3 + i] = er[i] * so
    return ep_n, er_n


@njit(cache=True)
def tracking_step(p: np.ndarray, R: np.ndarray, J: np.ndarray, p_target: np.ndarray, R_target: np.ndarray,
                  q: np.ndarray, lower: np.ndarray, upper: np.ndarray, q_rest: np.ndarray, max_pos: float,
                  max_rot: float, damping: float, max_step: float, null_gain: float, q_new: np.ndarray
                  ) -> tuple[float, float]:
    """One control step of the arm towards a moving target: the `capped_pose_error` and one `dls_step`
    into ``q_new`` (n,). Returns ``(|e_p|, |e_o|)``, the uncapped errors (the caller's tracking check)."""
    err = np.empty(6)
    ep_n, er_n = capped_pose_error(p, R, p_target, R_target, max_pos, max_rot, err)
    q_new[:] = _dls_step(J, err, q, lower, upper, damping, q_rest, null_gain, max_step)
    return ep_n, er_n


@njit(cache=True)
def ik_iteration(p: np.ndarray, R: np.ndarray, J: np.ndarray, p_target: np.ndarray, R_target: np.ndarray,
                 q: np.ndarray, lower: np.ndarray, upper: np.ndarray, q_rest: np.ndarray, max_pos: float,
                 max_rot: float, damping: float, null_gain: float, max_step: float) -> tuple[np.ndarray, float]:
    """One iteration of an IK to a fixed pose: the `capped_pose_error` and the `dls_step` it asks for
    from ``q``. Returns ``(q_new, |error|)`` (the norm as numpy's ``np.linalg.norm``: the square root
    of BLAS's ddot)."""
    err = np.empty(6)
    capped_pose_error(p, R, p_target, R_target, max_pos, max_rot, err)
    return _dls_step(J, err, q, lower, upper, damping, q_rest, null_gain, max_step), math.sqrt(np.dot(err, err))


@njit(cache=True)
def same_pose(p0: np.ndarray, R0: np.ndarray, p1: np.ndarray, R1: np.ndarray) -> bool:
    """Whether two poses (p (3,), R (3, 3)) are exactly equal (``np.array_equal`` of both parts)."""
    for i in range(3):
        if p0[i] != p1[i]:
            return False
        for j in range(3):
            if R0[i, j] != R1[i, j]:
                return False
    return True


@njit(cache=True)
def largest_change(q_new: np.ndarray, q: np.ndarray) -> float:
    """``max |q_new - q|`` (rad): the largest joint motion of a step."""
    best = 0.0
    for i in range(q.shape[0]):
        d = abs(q_new[i] - q[i])
        if d != d:   # NaN: no convergence
            return math.inf
        best = max(best, d)
    return best


def pose_error(p: np.ndarray, R: np.ndarray, p_target: np.ndarray, R_target: np.ndarray | None,
               k_pos: float = 1.0, k_rot: float = 1.0, max_pos: float | None = None,
               max_rot: float | None = None) -> np.ndarray:
    """Stacked error ``[k_pos (p* - p); k_rot rot(R* R^T)]`` (6,) or (3,) without orientation.

    ``max_pos`` (m) and ``max_rot`` (rad) cap the norm of each part before the gain (a
    Cartesian speed limit that keeps DLS steps small).
    """
    if R_target is None:
        ep = np.asarray(p_target, dtype=float) - np.asarray(p, dtype=float)
        if max_pos is not None:
            nrm = vec_norm(ep)
            if nrm > max_pos:
                ep = ep * (max_pos / nrm)
        return k_pos * ep
    err = np.empty(6)
    capped_pose_error(np.asarray(p, dtype=float), np.ascontiguousarray(R, dtype=float),
                      np.asarray(p_target, dtype=float), np.ascontiguousarray(R_target, dtype=float),
                      math.inf if max_pos is None else float(max_pos), math.inf if max_rot is None else float(max_rot),
                      err)
    return np.concatenate([k_pos * err[:3], k_rot * err[3:]])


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
