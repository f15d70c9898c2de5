"""Grasp force balance and tactile force regulation (paper Section II-D, Eq. 11).

The contact forces of a grasp split into a part that balances the external wrench and an
internal (squeezing) part that moves along the synergy directions (Eq. 11)::

    f_c = pinv(G) w + xi E de

* `grasp_matrix` builds G (6 x 3n) from the contact points (point contacts with friction).
* `balancing_forces` is ``pinv(G) w`` for the wrench the hand must apply to the object
  (its weight and inertia, `object_wrench`).
* `friction_margin` applies the Coulomb cone. The paper prints
  ``F_z / sqrt(F_x^2 + F_y^2) > mu``; the standard Coulomb condition, used here (see
  ``NOTES.md``), is ``sqrt(F_t1^2 + F_t2^2) <= mu F_n`` with ``F_n`` along the contact normal.
  The *friction margin* of a contact is ``1 - |F_t| / (mu F_n)``: 1 with no tangential load,
  0 on the verge of slipping, negative outside the cone (slipping).
* `GripRegulator` turns measured 3-axis fingertip forces into the amplitude of the internal
  squeeze along the synergy closing direction ``de``: it tracks a grip force that keeps every
  contact's margin above a target, never below the task's minimum grip force and never above
  the object's force limit (times a safety factor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

GRAVITY = np.array([0.0, 0.0, -9.81])


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``S(v)`` with ``S(v) x = v x x``; v shape (3,) -> (3, 3)."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def grasp_matrix(contact_points: np.ndarray, object_point: np.ndarray) -> np.ndarray:
    """Grasp matrix of point contacts with friction.

    Parameters
    ----------
    contact_points : array, shape (n, 3)
        Contact positions in the world (or any common) frame (m).
    object_point : array, shape (3,)
        The object's reference point (its centre of mass) in the same frame (m).

    Returns
    -------
    G : array, shape (6, 3 n)
        Maps stacked contact forces ``f (3 n,)`` (same frame) to the wrench on the object
        ``[force; torque about object_point]``: ``w = G f``.
    """
    return _grasp_matrix(np.atleast_2d(np.asarray(contact_points, dtype=float)),
                         np.asarray(object_point, dtype=float).reshape(3))


@njit(cache=True)
def _grasp_matrix(p: np.ndarray, o: np.ndarray) -> np.ndarray:
    """`grasp_matrix`: per contact the block ``[I; S(p_i - o)]`` (`skew`)."""
    n = p.shape[0]
    G = np.zeros((6, 3 * n))
    for i in range(n):
        x, y, z = p[i, 0] - o[0], p[i, 1] - o[1], p[i, 2] - o[2]
        c = 3 * i
        G[0, c] = G[1, c + 1] = G[2, c + 2] = 1.0
        G[3, c + 1], G[3, c + 2] = -z, y
        G[4, c], G[4, c + 2] = z, -x
        G[5, c], G[5, c + 1] = -y, x
    return G


def object_wrench(mass: float, acceleration: np.ndarray | None = None,
                  angular_acceleration: np.ndarray | None = None,
                  inertia: np.ndarray | None = None, gravity: np.ndarray = GRAVITY) -> np.ndarray:
    """Wrench ``w (6,)`` the hand must apply to hold an object of ``mass`` (kg).

    ``w = [m (a - g); I alpha]`` (Newton-Euler about the centre of mass, gyroscopic term
    neglected at grasp speeds); with no acceleration it is the weight compensation
    ``[0, 0, m |g|, 0, 0, 0]``.
    """
    a = np.zeros(3) if acceleration is None else np.asarray(acceleration, dtype=float)
    w = np.zeros(6)
    w[:3] = mass * (a - np.asarray(gravity, dtype=float))
    if angular_acceleration is not None and inertia is not None:
        w[3:] = np.asarray(inertia, dtype=float) @ np.asarray(angular_acceleration, dtype=float)
    return w


def balancing_forces(G: np.ndarray, wrench: np.ndarray, rcond: float = 1e-6) -> np.ndarray:
    """Minimum-norm contact forces ``pinv(G) w`` (first term of Eq. 11); shape (n, 3).

    The pseudo-inverse is ``np.linalg.pinv``'s own steps for one real matrix (thin SVD, singular
    values at most ``rcond`` times the largest dropped, ``V diag(1/s) U^T``), compiled (`_pinv_apply`):
    the SVD and the products are the LAPACK and BLAS routines numpy calls (numpy's numbers on the
    locked stack, docs/simulation.md "Speed of the control step"), without numpy's checks for stacks
    and complex input, which cost more than the SVD of a 6 x 3n G."""
    G = np.ascontiguousarray(G, dtype=float)
    if G.size == 0:   # no contacts: no forces (as pinv of an empty matrix)
        return np.zeros((0, 3))
    return _pinv_apply(G, np.ascontiguousarray(wrench, dtype=float), float(rcond)).reshape(-1, 3)


@njit(cache=True)
def _pinv_apply(G: np.ndarray, w: np.ndarray, rcond: float) -> np.ndarray:
    """``pinv(G) w`` (3n,) by np.linalg.pinv's steps: ``u, s, vt = svd(G)``, ``1 / s`` where ``s >
    rcond max(s)`` (else 0), ``vt.T @ (s[:, None] * u.T) @ w``."""
    u, s, vt = np.linalg.svd(G, full_matrices=False)
    cut = rcond * s.max()
    for i in range(s.shape[0]):
        s[i] = 1.0 / s[i] if s[i] > cut else 0.0
    su = np.empty((s.shape[0], u.shape[0]))   # s[:, None] * u.T
    for i in range(s.shape[0]):
        for j in range(u.shape[0]):
            su[i, j] = s[i] * u[j, i]
    return np.dot(np.dot(vt.T, su), w)


def internal_force_basis(G: np.ndarray, rcond: float = 1e-9) -> np.ndarray:
    """Orthonormal basis of the null space of G (internal forces), shape (3 n, r)."""
    u, s, vt = np.linalg.svd(G)
    rank = int(np.sum(s > rcond * max(s.max(), 1.0)))
    return vt[rank:].T


@njit(cache=True)
def to_contact_frames(forces: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Express forces (n, 3) in contact frames: ``[normal, |tangential|, 0]`` per contact.

    The normal points *into* the object (the direction a fingertip pushes); ``normals`` (n, 3)
    need not be unit. Returns shape (n, 3) with column 0 the normal component and column 1 the
    tangential magnitude.
    """
    n = forces.shape[0]
    out = np.zeros((n, 3))
    for i in range(n):
        n0, n1, n2 = normals[i, 0], normals[i, 1], normals[i, 2]
        d = max(math.sqrt(n0 * n0 + n1 * n1 + n2 * n2), 1e-12)
        n0, n1, n2 = n0 / d, n1 / d, n2 / d
        f0, f1, f2 = forces[i, 0], forces[i, 1], forces[i, 2]
        fn = f0 * n0 + f1 * n1 + f2 * n2
        t0, t1, t2 = f0 - fn * n0, f1 - fn * n1, f2 - fn * n2
        out[i, 0] = fn
        out[i, 1] = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    return out


@njit(cache=True)
def contact_margin(fn: float, ft: float, mu: float, min_normal: float = 1e-3) -> float:
    """The Coulomb friction margin ``1 - F_t / (mu F_n)`` of one contact with normal force ``fn`` and
    tangential magnitude ``ft`` (N); ``nan`` off contact (``fn <= min_normal``). `friction_margin` of
    every contact, and the band regulator's slip test (`_force_target`)."""
    return 1.0 - ft / (mu * fn) if fn > min_normal else np.nan


@njit(cache=True)
def friction_margin(forces: np.ndarray, mu: float, min_normal: float = 1e-3) -> np.ndarray:
    """Coulomb friction margin of each contact.

    Parameters
    ----------
    forces : array, shape (n, 3)
        Contact forces in contact frames ``[F_n, F_t1, F_t2]`` (N), the layout of the 3-axis
        fingertip sensors (normal first; a positive normal presses on the object).
    mu : float
        Coulomb friction coefficient, > 0.
    min_normal : float
        Contacts with ``F_n`` below this (N) are not in contact: margin ``nan``.

    Returns
    -------
    margin : array, shape (n,)
        ``1 - sqrt(F_t1^2 + F_t2^2) / (mu F_n)``: inside the cone iff ``margin >= 0``.
    """
    n = forces.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = contact_margin(forces[i, 0], math.hypot(forces[i, 1], forces[i, 2]), mu, min_normal)
    return out


def inside_friction_cone(forces: np.ndarray, mu: float | np.ndarray) -> np.ndarray:
    """Boolean per contact: ``sqrt(F_t1^2 + F_t2^2) <= mu F_n`` (Coulomb) and ``F_n > 0``."""
    f = np.atleast_2d(np.asarray(forces, dtype=float))
    return (f[:, 0] > 0) & (np.hypot(f[:, 1], f[:, 2]) <= np.asarray(mu) * f[:, 0])


def required_normal_force(tangential: np.ndarray, mu: float, margin_target: float) -> np.ndarray:
    """Normal force that puts a contact with tangential load ``|F_t|`` at ``margin_target``.

    ``F_n = |F_t| / (mu (1 - margin_target))`` (`cone_capacity`); shape follows ``tangential``.
    """
    return np.asarray(tangential, dtype=float) / cone_capacity(mu, margin_target)


@njit(cache=True)
def cone_capacity(mu: float, margin_target: float) -> float:
    """``mu (1 - margin_target)``: the tangential load a contact carries per newton of normal force at
    the friction margin ``margin_target`` (the divisor of every normal force a regulator asks for)."""
    return mu * (1.0 - margin_target)


def squeeze_for_wrench(G: np.ndarray, wrench: np.ndarray, normals: np.ndarray, mu: float,
                       margin_target: float) -> float:
    """Smallest common normal force per contact that holds ``wrench`` inside the friction cones.

    The balancing forces ``pinv(G) w`` are split into normal and tangential parts at each
    contact; the internal squeeze adds normal force until every contact reaches
    ``margin_target`` (a grasp whose squeeze is shared equally along the synergy direction).
    No contacts need no force (0).
    """
    G = np.ascontiguousarray(G, dtype=float)
    if G.size == 0:
        return 0.0
    return _squeeze_for_wrench(G, np.ascontiguousarray(wrench, dtype=float),
                               np.ascontiguousarray(normals, dtype=float).reshape(-1, 3), float(mu),
                               float(margin_target))


@njit(cache=True)
def _squeeze_for_wrench(G: np.ndarray, w: np.ndarray, normals: np.ndarray, mu: float, margin_target: float) -> float:
    """`squeeze_for_wrench` of a non-empty G: ``max(required_normal_force(|F_t|) - F_n)`` over the
    contacts of the balancing forces, at least 0 (NaN kept)."""
    cf = to_contact_frames(_pinv_apply(G, w, 1e-6).reshape(-1, 3), normals)
    den = cone_capacity(mu, margin_target)
    need = cf[0, 1] / den - cf[0, 0]
    for i in range(1, cf.shape[0]):
        v = cf[i, 1] / den - cf[i, 0]
        if math.isnan(v) or v > need:   # as np.max: a NaN wins
            need = v if not math.isnan(need) else need
    return 0.0 if 0.0 > need else need


@njit(cache=True)
def inertial_squeeze(points: np.ndarray, centre: np.ndarray, mass: float, accel: np.ndarray, mu: float,
                     margin_target: float) -> float:
    """`squeeze_for_wrench` of the wrench `object_wrench` (``m (a - g)``, no torque) of an object of
    ``mass`` (kg) accelerating at ``accel`` (3,) (m/s^2), held at the contact ``points`` (n, 3), n >= 1,
    around ``centre`` (3,) with the contact normals towards it: the grasp matrix, the wrench, the
    balancing forces and the cones in one compiled pass (`squeeze_for_wrench`'s numbers)."""
    w = np.zeros(6)
    for i in range(3):
        w[i] = mass * (accel[i] - GRAVITY[i])
    normals = np.empty_like(points)
    for k in range(points.shape[0]):
        for r in range(3):
            normals[k, r] = centre[r] - points[k, r]
    return _squeeze_for_wrench(_grasp_matrix(points, centre), w, normals, mu, margin_target)


def grip_weights(fingers: tuple[str, ...] | list[str]) -> np.ndarray:
    """Weights w with ``grip = w . F_n`` = the grip force of a thumb-opposition grasp.

    The thumb pushes against the sum of the opposing fingers; the grip force is the mean of the
    two sides, ``(F_thumb + sum_f F_f) / 2`` (equal to either side when the grasp is balanced).
    """
    return np.full(len(fingers), 0.5) if "thumb" in fingers else np.full(len(fingers), 1.0 / len(fingers))


@dataclass
class RegulatorConfig:
    """Parameters of the tactile grip regulator (forces in N, gains per second)."""

    force_min: float            # grip floor (paper: ~2.4 N)
    force_max: float            # regulation ceiling (paper: ~3.2 N egg, ~4.3 N bottle)
    force_limit: float          # object's damage threshold per contact
    safety: float = 0.8         # never command more than safety * force_limit
    margin_target: float = 0.5  # keep each contact's friction margin above this
    gain: float = 0.02          # squeeze amplitude change per N of force error per second
    slip_boost: float = 1.5     # extra force target factor when a margin drops below 0
    max_rate: float = 0.6       # max squeeze amplitude change per second


@dataclass
class GripRegulator:
    """Squeeze along the synergy closing direction to keep the grip in its force window.

    The regulated variable is the squeeze amplitude ``s`` (synergy units): the hand is
    commanded ``e = e_g + s de`` where ``de`` is the unit closing direction of the grasp in
    synergy space (`ks_cli.control.mapping.GraspMapping.squeeze_direction`), the ``xi E de``
    term of Eq. 11. The force target at each step is

    ``f* = clip(max(force_min, f_wrench, max_i |F_t,i| / (mu (1 - m*))), force_min, f_top)``

    with ``f_top = min(force_max, safety * force_limit)``; ``s`` integrates the error between
    ``f*`` and the grip force (`grip_weights`: the force squeezing the object), and backs off
    quickly when the strongest contact exceeds ``safety * force_limit``: the error becomes
    ``min(f* - grip, 4 (safety force_limit - max_i F_n,i))`` and the target that `target_`
    reports (the desired grip of the current-driven force loop, `ks_cli.control.current_law`)
    becomes ``grip + error`` (>= 0), so that the back-off acts on the squeeze ``s`` of the
    position-driven fingers and on the currents of the force-driven ones alike.
    """

    config: RegulatorConfig
    mu: float
    s: float = 0.0
    target_: float = field(default=0.0, init=False)
    grip_: float = field(default=0.0, init=False)

    def reset(self, s: float = 0.0) -> None:
        self.s = float(s)
        self.target_ = 0.0
        self.grip_ = 0.0

    def set_squeeze(self, s: float) -> None:
        """The squeeze after the caller's clamp (its servo range)."""
        self.s = float(s)

    def _params(self) -> tuple[float, ...]:
        c = self.config
        return (c.force_min, c.force_max, c.force_limit, c.safety, c.margin_target, c.gain, c.slip_boost, c.max_rate,
                float(self.mu))

    def force_target(self, forces: np.ndarray, f_wrench: float = 0.0) -> float:
        """The grip force target f* (N) for contact forces (n, 3) ``[F_n, F_t1, F_t2]``."""
        return _force_target(np.asarray(forces, dtype=float).reshape(-1, 3), float(f_wrench), *self._params())

    def update(self, forces: np.ndarray, dt: float, f_wrench: float = 0.0,
               grip: np.ndarray | None = None) -> float:
        """One regulation step; returns the new squeeze amplitude ``s``.

        Parameters
        ----------
        forces : array, shape (n, 3)
            Forces of the grasping fingertips in contact frames ``[F_n, F_t1, F_t2]`` (N).
        dt : float
            Control period (s).
        f_wrench : float
            Normal force per contact that the current wrench needs (`squeeze_for_wrench`).
        grip : array (n,), optional
            Weights of the contacts' normal forces in the regulated grip force (default: the
            mean over all contacts). For a thumb-opposition grasp, `grip_weights` gives the
            grip force: the force squeezing the object, the mean of the thumb's side and the
            opposing fingers' side.
        """
        f = np.asarray(forces, dtype=float).reshape(-1, 3)
        w = np.full(len(f), 1.0 / max(len(f), 1)) if grip is None else np.asarray(grip, dtype=float)
        self.s, self.target_, self.grip_ = _regulate(f, w, float(self.s), float(dt), float(f_wrench), *self._params())
        return self.s


@njit(cache=True)
def _force_target(f: np.ndarray, f_wrench: float, force_min: float, force_max: float, force_limit: float,
                  safety: float, margin_target: float, gain: float, slip_boost: float, max_rate: float,
                  mu: float) -> float:
    """`GripRegulator.force_target` (class docstring): the largest of the floor, the wrench need and
    the normal force that puts the most loaded contact at the margin target, boosted while a
    contact slips, within ``[force_min, min(force_max, safety force_limit)]``."""
    need = 0.0
    slipping = False
    den = cone_capacity(mu, margin_target)
    for i in range(f.shape[0]):
        ft = math.hypot(f[i, 1], f[i, 2])
        need = max(need, ft / den)
        if contact_margin(f[i, 0], ft, mu) < 0.0:   # outside the cone (nan off contact: not slipping)
            slipping = True
    target = max(force_min, f_wrench, need)
    if slipping:
        target *= slip_boost
    top = min(force_max, safety * force_limit)
    return min(max(target, force_min), max(top, force_min))


@njit(cache=True)
def _regulate(f: np.ndarray, w: np.ndarray, s: float, dt: float, f_wrench: float, force_min: float, force_max: float,
              force_limit: float, safety: float, margin_target: float, gain: float, slip_boost: float,
              max_rate: float, mu: float) -> tuple[float, float, float]:
    """One `GripRegulator.update`: ``(s, target, grip)`` after the step (class docstring)."""
    target = _force_target(f, f_wrench, force_min, force_max, force_limit, safety, margin_target, gain, slip_boost,
                           max_rate, mu)
    level = 0.0
    strongest = 0.0
    for i in range(f.shape[0]):
        level += w[i] * f[i, 0]
        strongest = max(strongest, f[i, 0]) if i else f[i, 0]
    err = target - level
    ceiling = safety * force_limit
    if f.shape[0] and strongest > ceiling:   # about to damage the object: back off hard
        err = min(err, 4.0 * (ceiling - strongest))
        # the back-off reaches the force target too: with current-driven fingers the target (not s)
        # is what the force loop commands, so a back-off on s alone would never act
        target = max(min(target, level + err), 0.0)
    ds = min(max(gain * err, -max_rate), max_rate) * dt
    return s + ds, target, level
