"""Object pose and size -> synergy coefficients of the grasp and manipulation (paper Eq. 7).

The paper's Eq. 7 (``e_O = C_h E^+ O_p  int A_m^+``, with a joint compliance matrix and a
motion transfer matrix) is not specified well enough to implement literally; following
``NOTES.md`` it is implemented as a *kinematic mapping in synergy space*:

1. **Grasp end-point e_g.** The grasp aperture ``a(e)`` is the distance between the thumb tip
   and the mean of the opposing fingertips of the grasp (tripod: index and middle) in the palm
   frame, with the fingertips given by the hand's forward kinematics
   (`ks_cli.control.kinematics.fingertip_positions`) at ``theta = clip(theta_0 + E e)``. The
   grasp coefficients solve the regularised least-squares problem

       e_g = argmin_e  (a(e) - a*)^2 / s_a^2 + |e - e_prior|^2 / s_e^2

   by Gauss-Newton with a numerical Jacobian, where the requested aperture ``a*`` is the
   object's width across the grasp plus the pad thickness (fingertips *on* the surface, the
   tactile regulator then squeezes), and ``e_prior`` is the demonstrated grasp end-point of the
   synergy model (the KMP reference at the end of the grasp phase): of all postures with the
   right aperture, the one closest to what the human did.
2. **Grasp centre.** The object's centre must sit at the midpoint between the thumb tip and the
   opposing fingertips' mean; that point in the palm frame (`GraspMapping.center_palm`) tells the
   arm where to put the palm relative to the object.
3. **Squeeze direction de.** The unit direction in synergy space along which the aperture
   closes fastest, ``de = -grad a / |grad a|``: the internal-force direction ``xi E de`` of
   Eq. 11 that the tactile regulator moves along. ``aperture_rate = |grad a|`` (m per synergy
   unit) converts a desired penetration into synergy units.
4. **Manipulation via-points e_m.** Egg: a small change along the synergy component that keeps
   the aperture (``delta - (delta . de) de``): the fingers roll relative to the thumb, a small
   rotation of the held object as the paper's "rotation primitives". Ketchup: a squeeze of the
   index and middle against the thumb, ``e_g + delta`` with delta along ``de`` (its amount set
   by the tactile regulator at run time). Both become `KMP.add_via_points`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from ks_cli.control.kinematics import FINGERS
from ks_cli.errors import KsError

FINGER_ORDER = FINGERS   # the pads in order (one definition: ks_cli.control.kinematics.FINGERS)

FingertipFn = Callable[[np.ndarray], np.ndarray]


def default_fingertips(hand) -> FingertipFn:
    """Fingertip positions of the real hand model: ``theta (J,) -> (5, 3)`` in the palm frame."""
    from ks_cli.control.kinematics import fingertip_positions, hand_geometry

    geom = hand_geometry(hand)
    return lambda theta: np.asarray(fingertip_positions(hand, theta, geom), dtype=float)


def default_pad_normals(hand) -> FingertipFn:
    """Outward pad normals of the real hand model: ``theta (J,) -> (5, 3)`` in the palm frame."""
    from ks_cli.control.kinematics import fingertip_frames, hand_geometry

    geom = hand_geometry(hand)
    return lambda theta: np.asarray(fingertip_frames(hand, theta, geom)[:, :3, 2], dtype=float)


@dataclass(frozen=True)
class GraspMapping:
    """Result of `map_grasp` (all coordinates in the palm frame, metres).

    Attributes
    ----------
    e_grasp : (k,) synergy coefficients of the grasp end-point e_g.
    theta_grasp : (J,) joint angles ``clip(theta_0 + E e_g)`` (rad).
    aperture : achieved aperture (m).
    aperture_target : requested aperture (m).
    center_palm : (3,) where the object's centre sits relative to the palm.
    squeeze_direction : (k,) unit closing direction de in synergy space.
    aperture_rate : m of aperture change per synergy unit along de.
    fingertips : (5, 3) fingertip positions at the grasp.
    residual : aperture error (m).
    """

    e_grasp: np.ndarray
    theta_grasp: np.ndarray
    aperture: float
    aperture_target: float
    center_palm: np.ndarray
    squeeze_direction: np.ndarray
    aperture_rate: float
    fingertips: np.ndarray
    residual: float

    def squeeze(self, penetration: float) -> np.ndarray:
        """Synergy coefficients that close the aperture by ``penetration`` metres beyond e_g."""
        return self.e_grasp + self.squeeze_direction * (penetration / max(self.aperture_rate, 1e-9))


@njit(cache=True)
def joint_posture(e: np.ndarray, E: np.ndarray, theta0: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray) -> np.ndarray:
    """`posture` of float arrays, ``E`` C-contiguous (the control step's call, without the conversions)."""
    J, k = E.shape
    out = np.empty(J)
    for j in range(J):
        v = theta0[j]
        for i in range(k):
            v += E[j, i] * e[i]
        out[j] = min(max(v, lower[j]), upper[j])
    return out


def posture(e: np.ndarray, E: np.ndarray, theta0: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Joint angles ``clip(theta_0 + E e, lower, upper)`` (rad), shape (J,) (Eq. 1 back to the joints)."""
    return joint_posture(np.asarray(e, dtype=float), np.ascontiguousarray(E, dtype=float),
                         np.asarray(theta0, dtype=float), np.asarray(lower, dtype=float),
                         np.asarray(upper, dtype=float))


def _finger_index(fingers: tuple[str, ...]) -> tuple[int, list[int]]:
    for f in fingers:
        if f not in FINGER_ORDER:
            raise KsError(f"unknown finger '{f}' (expected some of {', '.join(FINGER_ORDER)})")
    if "thumb" not in fingers:
        raise KsError("a grasp needs the thumb")
    others = [FINGER_ORDER.index(f) for f in fingers if f != "thumb"]
    if not others:
        raise KsError("a grasp needs at least one finger opposing the thumb")
    return 0, others


def aperture_of(tips: np.ndarray, fingers: tuple[str, ...]) -> tuple[float, np.ndarray]:
    """Aperture (m) and grasp centre (3,) from fingertip positions (5, 3)."""
    th, others = _finger_index(fingers)
    opp = tips[others].mean(axis=0)
    return float(np.linalg.norm(tips[th] - opp)), 0.5 * (tips[th] + opp)


def map_grasp(
    object_width: float,
    E: np.ndarray,
    theta0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    fingertips: FingertipFn,
    *,
    fingers: tuple[str, ...] = ("thumb", "index", "middle"),
    pad_thickness: float = 0.0,
    e_prior: np.ndarray | None = None,
    pad_normals: FingertipFn | None = None,
    sigma_surface: float = 1e-3,
    sigma_normal: float = 0.25,
    sigma_prior: float = 0.5,
    iters: int = 60,
    fd_step: float = 1e-4,
) -> GraspMapping:
    """Grasp end-point e_g whose fingertips close on an object of width ``object_width``.

    Levenberg-Marquardt over e minimises the sum of squares of

    * ``(a(e) - a*) / sigma_surface``: the aperture (thumb pad to the mean of the opposing pads)
      equals the object's width, so the pads land on its surface;
    * ``(1 - n_f(e) . (c(e) - p_f) / |c(e) - p_f|) / sigma_normal`` for every grasping finger when
      ``pad_normals`` is given: the pads (the tactile sensors) face the grasp centre c(e);
    * ``(e - e_prior) / sigma_prior``: closest to the demonstrated grasp.

    Parameters
    ----------
    object_width : float
        Object extent across the grasp (m), e.g. the egg's minor diameter.
    E : array, shape (J, k)
        Synergy matrix.
    theta0 : array, shape (J,)
        Nominal posture (rad).
    lower, upper : arrays, shape (J,)
        Joint limits (rad).
    fingertips : callable ``theta (J,) -> (5, 3)``
        Hand forward kinematics to the fingertip pads (palm frame, order thumb, index, middle,
        ring, little).
    fingers : grasping fingers (must include the thumb).
    pad_thickness : float
        Extra distance between the pad point and the surface (m).
    e_prior : array, shape (k,), optional
        Demonstrated grasp end-point (default zeros: the nominal posture).
    pad_normals : callable ``theta (J,) -> (5, 3)``, optional
        Outward unit normals of the pads (palm frame).

    Returns
    -------
    GraspMapping
        ``aperture`` is the thumb-to-opposing-fingers distance at e_g; ``center_palm`` the grasp
        centre (where the object's centre goes).
    """
    E = np.asarray(E, dtype=float)
    if E.ndim != 2 or E.shape[0] != len(theta0):
        raise KsError(f"synergy matrix has shape {E.shape}, expected ({len(theta0)}, k)")
    if not (object_width > 0 and np.isfinite(object_width)):
        raise KsError(f"object width must be a positive number of metres, got {object_width!r}")
    k = E.shape[1]
    th_i, others = _finger_index(fingers)
    idx = [th_i] + others
    target = float(object_width + 2.0 * pad_thickness)
    e0 = np.zeros(k) if e_prior is None else np.asarray(e_prior, dtype=float).copy()
    prior = e0.copy()
    x = e0.copy()

    def residual(e_: np.ndarray) -> np.ndarray:
        th = posture(e_, E, theta0, lower, upper)
        tips_all = fingertips(th)
        a_, c_ = aperture_of(tips_all, fingers)
        parts = [np.array([(a_ - target) / sigma_surface])]
        if pad_normals is not None:
            tips = tips_all[idx]
            d = c_[None, :] - tips
            dist = np.linalg.norm(d, axis=1)
            nrm = pad_normals(th)[idx]
            parts.append((1.0 - np.sum(nrm * d, axis=1) / np.maximum(dist, 1e-9)) / sigma_normal)
        parts.append((e_ - prior) / sigma_prior)
        return np.concatenate(parts)

    def jac(x_: np.ndarray, r0: np.ndarray) -> np.ndarray:
        Jm = np.zeros((r0.size, x_.size))
        for j in range(x_.size):
            dx = np.zeros(x_.size)
            dx[j] = fd_step
            Jm[:, j] = (residual(x_ + dx) - r0) / fd_step
        return Jm

    # Levenberg-Marquardt: distances are strongly non-linear in some synergies, so plain
    # Gauss-Newton can cycle; steps are accepted only when they lower the cost.
    r = residual(x)
    cost = float(r @ r)
    damping = 1e-3
    for _ in range(iters):
        Jr = jac(x, r)
        H = Jr.T @ Jr
        b = Jr.T @ r
        improved = converged = False
        for _ in range(12):
            step = -np.linalg.solve(H + damping * np.diag(np.diag(H) + 1e-12), b)
            nrm = np.linalg.norm(step)
            if nrm > 0.3:
                step *= 0.3 / nrm
            r_new = residual(x + step)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                x, r, improved = x + step, r_new, True
                converged = cost - c_new < 1e-10 * max(cost, 1.0)
                cost = c_new
                damping = max(damping / 3.0, 1e-9)
                break
            damping *= 4.0
        if not improved or converged:
            break
    e = x[:k]
    theta = posture(e, E, theta0, lower, upper)
    tips = fingertips(theta)
    a, center = aperture_of(tips, fingers)

    def ap(e_: np.ndarray) -> float:
        return aperture_of(fingertips(posture(e_, E, theta0, lower, upper)), fingers)[0]

    g = np.zeros(k)
    for j in range(k):
        d = np.zeros(k)
        d[j] = fd_step
        g[j] = (ap(e + d) - ap(e - d)) / (2 * fd_step)
    gn = float(np.linalg.norm(g))
    de = -g / gn if gn > 1e-12 else np.zeros(k)
    return GraspMapping(e_grasp=e, theta_grasp=theta, aperture=a, aperture_target=target, center_palm=center,
                        squeeze_direction=de, aperture_rate=gn, fingertips=tips, residual=a - target)


def open_posture(mapping: GraspMapping, clearance: float) -> np.ndarray:
    """Synergy coefficients that open the grasp by ``clearance`` metres of aperture (pre-grasp)."""
    return mapping.squeeze(-clearance)


def manipulation_via_points(mapping: GraspMapping, kind: str, delta: np.ndarray) -> np.ndarray:
    """Synergy coefficients of the manipulation end-point e_m (k,).

    ``kind`` ``"align"`` (egg): the aperture-preserving part of ``delta`` (a rolling rotation of
    the held object); ``"pour"`` (ketchup): ``delta`` projected on the squeeze direction (index
    and middle press against the thumb); ``"none"``: e_g.
    """
    de = mapping.squeeze_direction
    d = np.zeros(de.size)
    given = np.asarray(delta, dtype=float).ravel()[: de.size]
    d[: given.size] = given   # the paper's delta is for the first synergies; the rest are left alone
    if kind == "align":
        return mapping.e_grasp + (d - np.dot(d, de) * de)
    if kind == "pour":
        return mapping.e_grasp + max(np.dot(d, de), 0.0) * de
    return mapping.e_grasp.copy()
