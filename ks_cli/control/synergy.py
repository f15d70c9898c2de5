"""The synergy controller of the tasks (numpy only; no simulator).

* `SynergyReference`: what the controller needs from a synergy model for one object class.
* `SynergyPlan`: the KMP reference e(tau) (Eq. 2) adapted to the task through via-points and
  end-points only (pre-grasp, grasp, manipulation), with the paper's Cauchy kernel by default.
* `SynergyController`: the hand law. The hand posture is the Eq. 7 mapping
  ``theta = clip(theta_0 + E e)`` of ``e = e_kmp(tau) + de s / a`` (the reference plus the
  regulator's squeeze ``s`` along the unit closing direction ``de``, ``a`` the aperture rate),
  and ``s`` comes from the tactile grip regulator (Eq. 11, `ks_cli.control.grasp.GripRegulator`)
  with a wrench need computed from *sensed* data only (`ks_cli.control.sensed_contact`): the
  fingertip positions by forward kinematics of the encoders, the object's centre as perceived
  (carried by the palm once grasped) and the class's nominal mass and friction.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from ks_cli.control.grasp import GripRegulator, RegulatorConfig
from ks_cli.control.mapping import GraspMapping, joint_posture
from ks_cli.control.slip import SlipConfig, SlipRegulator
from ks_cli.errors import KsError

#: KMP kernels the tasks accept (`--kernel`); the paper runs its tasks with the Cauchy kernel.
TASK_KERNELS = ("cauchy", "gaussian", "exponential")
#: Modes of the hand law (`SynergyController`).
MODES = ("track", "grip", "hold", "pour", "release", "open", "fixed")


@njit(cache=True)
def min_jerk(u: float) -> float:
    """Minimum-jerk time scaling s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


@dataclass
class SynergyReference:
    """What the controller needs from a synergy model for one object.

    Attributes
    ----------
    joints : hand joint names of the model (must equal the hand's).
    E : (J, k) synergy matrix; theta0 : (J,) nominal posture.
    t : (N,) normalised reference times in [0, 1]; mu : (N, k); sigma : (N, k, k) (GMR).
    tau_pre : normalised time of the pre-grasp (start of the grasp closure).
    tau_grasp : normalised time at which the grasp closes (end of the grasp phase).
    tau_manip : normalised time at which the manipulation ends (before the release).
    e_grasp : (k,) the demonstrated grasp end-point (the mapping's prior).
    kmp_params : keyword arguments of `ks_cli.learning.kmp.KMP`.
    label : the object class the reference was learnt for.
    prior, descriptor_map : for a class the model has no demonstrations of (the pooled reference),
        the model's `ks_cli.learning.adaptation.TrainingPrior` and learned descriptor map: the plan
        adapts the pooled reference to the perceived object through them (`ks_cli.tasks.planning`);
        None for a class of its own.
    """

    joints: tuple[str, ...]
    E: np.ndarray
    theta0: np.ndarray
    t: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    tau_pre: float
    tau_grasp: float
    tau_manip: float
    e_grasp: np.ndarray
    kmp_params: dict[str, Any] = field(default_factory=dict)
    label: str = ""
    prior: Any = None
    descriptor_map: Any = None

    @property
    def k(self) -> int:
        return int(self.E.shape[1])


def check_reference(ref: SynergyReference, joints: tuple[str, ...], source: str = "model") -> None:
    """A model learnt on another hand (joint count or names) is a `KsError`."""
    joints = tuple(joints)
    if tuple(ref.joints) != joints:
        raise KsError(f"synergy model is for the joints {list(ref.joints)} ({len(ref.joints)} joints), "
                      f"but the hand has {list(joints)} ({len(joints)} joints)", source)
    if ref.E.shape[0] != len(joints):
        raise KsError(f"synergy matrix has {ref.E.shape[0]} rows for a {len(joints)}-joint hand", source)


def reference_from_model(model: Any, label: str, source: str = "model") -> SynergyReference:
    """The `SynergyReference` of object class ``label`` from a `ks_cli.learning.model.SynergyModel`
    (the pooled ``shared`` reference when the model has no demonstrations of that class; it then
    carries the model's prior and descriptor map, when the model has one, for the run-time adaptation)."""
    k = int(model.n_synergies)
    name = label if label in model.references else None
    r = model.reference(name)
    mu = np.asarray(r.mu, dtype=float)[:, :k]
    sigma = np.asarray(r.sigma, dtype=float)[:, :k, :k]
    ph = dict(r.phases)
    tau_pre, tau_g = ph.get("grasp", (0.25, 0.5))
    tau_m = ph.get("manipulate", (tau_g, 0.8))[1]
    return SynergyReference(joints=tuple(model.joints), E=np.asarray(model.synergies.matrix_, dtype=float),
                            theta0=np.asarray(model.synergies.nominal_, dtype=float), t=np.asarray(r.t, dtype=float),
                            mu=mu, sigma=sigma, tau_pre=float(tau_pre), tau_grasp=float(tau_g),
                            tau_manip=float(max(tau_m, tau_g + 0.05)),
                            e_grasp=np.asarray(r.e_g, dtype=float)[:k], label=str(r.name), **_adaptation_of(model, name))


def _adaptation_of(model: Any, name: str | None) -> dict[str, Any]:
    """The prior and the descriptor map of the pooled reference (nothing for a class of its own)."""
    dmap = getattr(model, "descriptor_map", None)
    if name is not None or dmap is None:
        return {}
    from ks_cli.learning.adaptation import model_prior

    return {"prior": model_prior(model), "descriptor_map": dmap}


class SynergyPlan:
    """KMP over the synergy reference with the task's via-points (Eq. 2).

    The demonstration database is fitted as learnt, with the object's adaptation track inserted
    when one is given (``track``: ``(t, mu, sigma)`` of `ks_cli.learning.adaptation.adapt`, for a
    class the model has no reference of); the task enters through via-points (``via_t``,
    ``via_e``, variance ``via_var``): the pre-grasp opening, the mapped grasp e_g (Eq. 7) and the
    manipulation end-point e_m. ``mean(tau)`` / ``std(tau)`` give the adapted reference e(tau) and
    its standard deviation on a grid.
    """

    def __init__(self, ref: SynergyReference, via_t: np.ndarray, via_e: np.ndarray, via_var: float = 1e-6,
                 grid: int = 201, kernel: str = "cauchy", length_scale: float = 0.08,
                 track: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> None:
        from ks_cli.learning.kmp import KMP
        from ks_cli.learning.kmp_database import insert_points

        if kernel not in TASK_KERNELS:
            raise KsError(f"unknown KMP kernel {kernel!r}; expected one of {', '.join(TASK_KERNELS)}")
        params = {"kernel": kernel, "length_scale": length_scale, "lam": 1.0, "lam_cov": 1.0}
        params.update(ref.kmp_params)
        params["with_velocity"] = False
        self.kernel = str(params["kernel"])
        db = (ref.t, np.asarray(ref.mu, dtype=float), ref.sigma)
        self.kmp = KMP(**params).fit(*(db if track is None else insert_points(*db, *track)))
        k = ref.k
        sig = np.repeat((via_var * np.eye(k))[None], len(via_t), axis=0)
        self.kmp.add_via_points(np.asarray(via_t, dtype=float), np.asarray(via_e, dtype=float), sig)
        self.grid = np.linspace(0.0, 1.0, grid)
        mean, cov = self.kmp.predict(self.grid, return_cov=True)
        self._mean = np.ascontiguousarray(mean, dtype=float)
        self._std = np.sqrt(np.maximum(np.einsum("nii->ni", cov), 0.0))

    def mean(self, tau: float) -> np.ndarray:
        """The reference e(tau) (k,) (a new array)."""
        return self._at(self._mean, tau)

    def std(self, tau: float) -> np.ndarray:
        """The reference's standard deviation at tau (k,) (a new array)."""
        return self._at(self._std, tau)

    def _at(self, table: np.ndarray, tau: float) -> np.ndarray:
        out = np.empty(table.shape[1])
        interp_rows(min(max(tau, 0.0), 1.0), self.grid, table, out)
        return out


@njit(cache=True)
def interp_rows(x: float, xp: np.ndarray, fp: np.ndarray, out: np.ndarray) -> None:
    """``np.interp(x, xp, fp[:, j])`` for every column j at once, into ``out`` (k,): ``xp`` (N,)
    increasing, ``fp`` (N, k); the end rows outside ``[xp[0], xp[-1]]``."""
    n = xp.shape[0]
    if x <= xp[0]:
        out[:] = fp[0]
        return
    if x >= xp[n - 1]:
        out[:] = fp[n - 1]
        return
    j = np.searchsorted(xp, x, side="right") - 1
    u = (x - xp[j]) / (xp[j + 1] - xp[j])
    for i in range(fp.shape[1]):
        out[i] = fp[j, i] + u * (fp[j + 1, i] - fp[j, i])


@njit(cache=True)
def _without_closing(e: np.ndarray, e_grasp: np.ndarray, de: np.ndarray) -> np.ndarray:
    """``e - ((e - e_g) . de) de``: the synergy coefficients without their component along the closing
    direction ``de`` relative to the grasp e_g (the product is BLAS's ddot, as numpy's)."""
    return e - np.dot(e - e_grasp, de) * de


@njit(cache=True)
def _along(e: np.ndarray, de: np.ndarray, c: float) -> np.ndarray:
    """``e + de c``: ``e`` moved by ``c`` along ``de`` (``e - de c`` is ``_along(e, de, -c)``, the same bits)."""
    return e + de * c


@njit(cache=True)
def _squeezed_posture(e: np.ndarray, de: np.ndarray, c: float, E: np.ndarray, theta0: np.ndarray, lower: np.ndarray,
                      upper: np.ndarray, e_out: np.ndarray, theta_out: np.ndarray) -> None:
    """``e_out = _along(e, de, c)`` and ``theta_out`` its `ks_cli.control.mapping.joint_posture`."""
    e_sq = _along(e, de, c)
    e_out[:] = e_sq
    theta_out[:] = joint_posture(e_sq, E, theta0, lower, upper)


@dataclass(frozen=True)
class ObjectPrior:
    """Nominal class priors the controller may use (not the episode's true values)."""

    mass: float          # kg
    friction: float      # Coulomb mu
    force_limit: float   # N, the class's nominal damage threshold


class SynergyController:
    """The hand law: Eq. 7 posture of the KMP reference plus the regulated squeeze (Eq. 11).

    Modes: ``track`` (follow the reference, no squeeze), ``grip`` (regulate to the grip floor),
    ``hold`` (regulate to the grip window and the wrench need), ``pour`` (hold the pour force),
    ``release`` (fade the squeeze and open), ``open`` (hold the open posture), ``fixed``
    (open loop: the reference plus a fixed squeeze, no tactile feedback).

    With touch (``grip``, ``hold``, ``pour``) the regulator owns the closing direction ``de``:
    the reference's component along ``de`` relative to e_g is removed, ``e = e_ref -
    ((e_ref - e_g) . de) de + de s / a``, so that the demonstrated squeeze of a manipulation
    segment does not fight the force regulation, while the reference's other components (the
    egg's rolling alignment) are followed. This is where Eq. 3 would fuse two competing
    references; here the two act on orthogonal subspaces, so their product is this sum
    (docs/tasks.md).
    """

    def __init__(self, ref: SynergyReference, mapping: GraspMapping, plan: SynergyPlan, lower: np.ndarray,
                 upper: np.ndarray, regulator: RegulatorConfig | SlipConfig, prior: ObjectPrior, *, s_max: float,
                 grip_weights: np.ndarray, e_open: np.ndarray, dt: float) -> None:
        self.ref, self.mapping, self.plan = ref, mapping, plan
        self.lower, self.upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        self.prior = prior
        # touch: the slip-aware regulator (`ks_cli.control.slip`) or the paper's force band (`GripRegulator`)
        self.regulator: Any = (SlipRegulator(regulator, mu=prior.friction) if isinstance(regulator, SlipConfig)
                               else GripRegulator(regulator, mu=prior.friction))
        # whether the grip phase already holds the object's predicted weight (the slip-aware regulator
        # does; the paper's band starts at its floor)
        self.loads_at_grip = isinstance(self.regulator, SlipRegulator)
        self.s_max = float(s_max)
        self.grip_w = np.asarray(grip_weights, dtype=float)
        self.e_open = np.asarray(e_open, dtype=float)
        self.dt = float(dt)
        self.s = 0.0
        self.mode = "track"
        self.tau = 0.0
        self.e_cmd = np.zeros(ref.k)
        self._E, self._theta0 = np.ascontiguousarray(ref.E, dtype=float), np.asarray(ref.theta0, dtype=float)
        self.theta_cmd = self.posture(self.e_cmd)
        self.release_e: np.ndarray | None = None
        self.wrench_need_ = 0.0
        self.pour_force = 0.0
        self._release0: tuple[float, np.ndarray] | None = None
        self.release_u = 0.0

    def posture(self, e: np.ndarray) -> np.ndarray:
        """The joint angles (J,) of synergy coefficients ``e`` (k,) (`ks_cli.control.mapping.posture`)."""
        return joint_posture(e, self._E, self._theta0, self.lower, self.upper)

    def squeezed(self, e: np.ndarray, s: float) -> np.ndarray:
        """The synergy coefficients ``e`` (k,) squeezed by the amplitude ``s`` (m): ``e + de s / a``
        along the closing direction ``de``, ``a`` the aperture rate (m of closure per synergy unit);
        ``s`` < 0 takes a squeeze back out."""
        return _along(e, self.mapping.squeeze_direction, s / max(self.mapping.aperture_rate, 1e-9))

    def squeezed_posture(self, e: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
        """`squeezed` and its `posture` in one compiled pass: ``(e + de s / a (k,), theta (J,))``."""
        e_out, theta = np.empty(self._E.shape[1]), np.empty(self._E.shape[0])
        _squeezed_posture(e, self.mapping.squeeze_direction, s / max(self.mapping.aperture_rate, 1e-9), self._E,
                          self._theta0, self.lower, self.upper, e_out, theta)
        return e_out, theta

    # ------------------------------------------------------------------ the policy's switches
    def set_mode(self, mode: str, *, pour_force: float | None = None) -> None:
        """Switch the hand law (class docstring); ``pour``: the grip force held while pouring (N)."""
        if mode not in MODES:
            raise ValueError(f"unknown hand-law mode {mode!r}; expected one of {MODES}")
        if self.mode == "grip" and mode == "hold" and isinstance(self.regulator, SlipRegulator):
            self.regulator.learn_contact()   # the settled grasp's working ratios (`ks_cli.control.slip`)
        self.mode = mode
        if pour_force is not None:
            self.pour_force = float(pour_force)

    def set_squeeze(self, s: float) -> None:
        """The open-loop squeeze amplitude ``s`` (synergy units) of the ``fixed`` mode."""
        self.s = float(s)

    def begin_release(self) -> None:
        """Start the release: the squeeze and the posture it fades from (`release_step`)."""
        self.mode = "release"
        s0 = self.s
        self._release0 = (s0, self.squeezed(self.e_cmd, -s0))

    def release_step(self, u: float) -> None:
        """Release progress ``u`` in [0, 1]: the squeeze faded to ``s0 (1 - u)``, the posture moved
        from the one held towards the open posture by ``u``."""
        s0, e_hold = self._release0
        self.release_u = float(u)
        self.s = s0 * (1 - u)
        self.release_e = e_hold + u * (self.e_open - e_hold)

    def settled_grip(self) -> float:
        """The grip force (N) above which the closing grasp counts as settled: the band's floor, or
        the slip-aware regulator's present target."""
        r = self.regulator
        return float(max(r.target_, r.config.floor)) if isinstance(r, SlipRegulator) else float(r.config.force_min)

    def update(self, contact: np.ndarray, *, tau: float | None = None, tactile: bool = True,
               wrench_need: float = 0.0, load: float | np.ndarray = 0.0,
               readings: np.ndarray | None = None) -> np.ndarray:
        """One control step of the hand; returns the joint targets theta (J,).

        ``contact`` : (n, 3) sensed forces of the grasping fingertips in estimated contact frames;
        ``load``: the load they carry (`sensed_load`: its world vector, or its magnitude), for the
        slip-aware regulator.
        """
        if tau is not None:
            self.tau = float(tau)
        e_ref = self.plan.mean(self.tau)
        mode = self.mode
        if mode == "release":
            e_base = self.release_e if self.release_e is not None else e_ref
        elif mode == "open":
            e_base = self.e_open
        else:
            e_base = e_ref
        if tactile and mode in ("grip", "hold", "pour"):
            # the regulator owns the closing direction de; the reference drives the rest of the
            # synergy space (its own squeeze along de would fight the force regulation)
            e_base = _without_closing(e_base, self.mapping.e_grasp, self.mapping.squeeze_direction)
            f_w = wrench_need if (mode != "grip" or self.loads_at_grip) else 0.0
            if mode == "pour":
                f_w = max(f_w, self.pour_force)
            if self.loads_at_grip:   # the slip-aware regulator follows the sensed load
                s = self.regulator.update(contact, self.dt, f_wrench=f_w, grip=self.grip_w, load=load,
                                          readings=readings)
            else:
                s = self.regulator.update(contact, self.dt, f_wrench=f_w, grip=self.grip_w)
            self.s = float(min(max(s, -0.01), self.s_max))
            self.regulator.set_squeeze(self.s)
        if mode in ("grip", "hold", "pour", "release", "fixed"):
            self.e_cmd, self.theta_cmd = self.squeezed_posture(e_base, self.s)
        else:
            self.e_cmd = e_base
            self.theta_cmd = self.posture(e_base)
        return self.theta_cmd

    def grip_force(self, contact: np.ndarray) -> float:
        return float(self.grip_w @ np.asarray(contact)[:, 0])
