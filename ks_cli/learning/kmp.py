"""Kernelized movement primitives (Huang et al., IJRR 2019; the paper's Eq. 2), the estimator.

Reference database: ``N`` points ``(t_n, mu_n (O,), Sigma_n (O, O))`` (from GMR). With the
block kernel matrix ``K`` (NO x NO, block (i, j) = ``k(t_i, t_j) I``, or its position/velocity
extension; `ks_cli.learning.kmp_database`) and the block-diagonal ``Sigma``, Eq. 2 reads

* mean ``E[xi(t*)] = k* (K + lam Sigma)^-1 mu`` (``mean_regularizer="covariance"``, the
  original KMP; ``"identity"`` uses ``lam I``, the paper's printed form);
* covariance ``D[xi(t*)] = (N / lam_cov) (k(t*, t*) - k* (K + lam_cov Sigma)^-1 k*^T)``.

With ``with_velocity=True`` the outputs are ``[e, de/dt]`` (O = 2k) and the kernel is extended
by finite differences with step ``dt`` exactly as the original KMP code (``kernel_extend``).
The exponential kernel is not differentiable at zero lag, so its ``k_vv`` grows like
``2 s2 / (l dt)`` on the diagonal and the system becomes white-noise-like and ill-conditioned:
`KMP` refuses ``kernel="exponential"`` with ``with_velocity=True``.

Numerics: the SPD systems are solved with Cholesky factors (`ks_cli.learning.spd.SPDSolver`:
computed once per lambda, reused for every prediction; jitter only when the factorisation fails,
recorded in ``jitter_``), never with an explicit inverse. Via-points (`KMP.add_via_points`)
update the factorisation instead of refactoring: an appended point borders the factor, a
replaced point is a rank-2O Woodbury update. Eq. 3 (`fuse`) lives in `ks_cli.learning.fusion`
and is re-exported here.
"""

from __future__ import annotations

import numpy as np

from ks_cli.learning._validation import LearningInputError, as_finite, check_fitted, positive
from ks_cli.learning.fusion import fuse
from ks_cli.learning.kernels import KERNEL_NAMES, get_kernel
from ks_cli.learning.kmp_database import assemble, check_database, gram_blocks
from ks_cli.learning.spd import SPDSolver

_QUERY_CHUNK = 256
_CACHE_ELEMENTS = 3e7   # query cross-kernels up to this size are predicted in one block and cached


class KMP:
    """Kernelized movement primitive over a reference database (Eq. 2) with via-points.

    Parameters
    ----------
    kernel : {"exponential", "gaussian", "cauchy"}, default "gaussian"
        Eqs. C, D, E.
    length_scale : float, default 0.1
        Kernel length scale l (units of t; 0.1 = a tenth of a normalised demonstration).
    signal_variance : float, default 1.0
        Kernel scale s2.
    alpha : float, default 1.0
        Cauchy mixing coefficient (ignored by the other kernels).
    lam : float, default 1.0
        Mean regulariser lambda (> 0).
    lam_cov : float, optional
        Covariance regulariser; default ``lam``.
    with_velocity : bool, default False
        Outputs are ``[e, de/dt]`` (O even); velocity kernel blocks by finite differences.
    dt : float, default 1e-3
        Finite-difference step of the velocity blocks (units of t).
    mean_regularizer : {"covariance", "identity"}, default "covariance"
        ``K + lam Sigma`` (original KMP) or ``K + lam I`` (the paper's printed Eq. 2).

    Attributes
    ----------
    t_ : ndarray, shape (N,)
        Reference times (appended via-points at the end).
    mu_ : ndarray, shape (N, O)
    sigma_ : ndarray, shape (N, O, O)
    n_outputs_ : int
    t_range_ : (float, float)
        Time range of the reference given to `fit` (via-points must lie within it).
    ref_step_ : float
        Median spacing of the reference times (a via-point within half of it replaces a point).
    jitter_ : dict
        Absolute diagonal jitter added to each factorisation (``{"mean": 0.0, "cov": 0.0}`` normally).
    n_via_points_ : int
        Via-points inserted since `fit`.
    n_refactorizations_ : int
        Full refactorisations after `fit` (only when the accumulated update rank grows large).
    """

    def __init__(self, kernel: str = "gaussian", length_scale: float = 0.1, signal_variance: float = 1.0,
                 alpha: float = 1.0, lam: float = 1.0, lam_cov: float | None = None,
                 with_velocity: bool = False, dt: float = 1e-3, mean_regularizer: str = "covariance") -> None:
        self.kernel = kernel
        self.length_scale = length_scale
        self.signal_variance = signal_variance
        self.alpha = alpha
        self.lam = lam
        self.lam_cov = lam_cov
        self.with_velocity = with_velocity
        self.dt = dt
        self.mean_regularizer = mean_regularizer

    # ================================================================ parameters
    def get_params(self) -> dict:
        """The constructor parameters (scikit-learn style)."""
        return {k: getattr(self, k) for k in ("kernel", "length_scale", "signal_variance", "alpha", "lam",
                                              "lam_cov", "with_velocity", "dt", "mean_regularizer")}

    def _validate_params(self) -> None:
        name = str(self.kernel).strip().lower()
        if name not in KERNEL_NAMES:
            raise LearningInputError(f"unknown kernel {self.kernel!r}; expected one of {', '.join(KERNEL_NAMES)}")
        self._kname = name
        self._kfun = get_kernel(name)
        self._kp = {"length_scale": positive(self.length_scale, "length_scale"),
                    "signal_variance": positive(self.signal_variance, "signal_variance"),
                    "alpha": positive(self.alpha, "alpha")}
        self._lam = positive(self.lam, "lam")
        self._lam_cov = self._lam if self.lam_cov is None else positive(self.lam_cov, "lam_cov")
        self._dt = positive(self.dt, "dt")
        if self.mean_regularizer not in ("covariance", "identity"):
            raise LearningInputError(
                f"mean_regularizer must be 'covariance' or 'identity', got {self.mean_regularizer!r}")
        if self.with_velocity and name == "exponential":
            raise LearningInputError(
                "the exponential kernel is not differentiable at zero lag, so its finite-difference velocity "
                "blocks make KMP ill-conditioned; use with_velocity=False or the gaussian/cauchy kernel")

    # ================================================================ kernel blocks
    def _blocks(self, t1: np.ndarray, t2: np.ndarray) -> list[list[np.ndarray]]:
        """Scalar Gram blocks G[p][q] (n1, n2), p, q in {position, velocity} (`gram_blocks`)."""
        return gram_blocks(self._kfun, self._kp, t1, t2, self.with_velocity, self._dt)

    def _assemble(self, t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
        """Full block kernel matrix, shape (n1 O, n2 O), point-major ordering (`assemble`)."""
        return assemble(self._blocks(t1, t2), self.n_outputs_)

    def _system(self, lam: float, use_sigma: bool) -> np.ndarray:
        """``K + lam Sigma`` (or ``K + lam I``) on the current database."""
        A = self._assemble(self.t_, self.t_)
        N, O = self.mu_.shape  # noqa: E741
        if use_sigma:
            A4 = A.reshape(N, O, N, O)
            idx = np.arange(N)
            A4[idx, :, idx, :] += lam * self.sigma_
        else:
            A.flat[:: A.shape[0] + 1] += lam
        return A


    def fit(self, t: np.ndarray, mu: np.ndarray, sigma: np.ndarray) -> KMP:
        """Store the reference database and factor the system(s).

        Parameters
        ----------
        t : array-like, shape (N,)
            Reference times.
        mu : array-like, shape (N, O)
            Reference means (with velocity: ``[e, de/dt]``, O = 2k).
        sigma : array-like, shape (N, O, O) (or (O, O), shared)
            Reference covariances (symmetric positive semi-definite).

        Returns
        -------
        self
        """
        self._validate_params()
        self.n_outputs_ = None
        t, mu, sigma = check_database(t, mu, sigma, "reference")
        O = mu.shape[1]  # noqa: E741
        if self.with_velocity and O % 2:
            raise LearningInputError(f"with_velocity=True needs an even output dimension [e, de/dt], got O={O}")
        self.n_outputs_ = O
        self._k_dims = O // 2 if self.with_velocity else O
        self.t_, self.mu_, self.sigma_ = t.copy(), mu.copy(), sigma.copy()
        ts = np.sort(t)
        self.t_range_ = (float(ts[0]), float(ts[-1]))
        self.ref_step_ = float(np.median(np.diff(ts))) if t.size > 1 else 0.0
        self.n_via_points_ = 0
        self.jitter_ = {"mean": 0.0, "cov": 0.0}
        self._cov_solver = None
        self._factor_mean()
        return self

    def _shares_cov(self) -> bool:
        return self.mean_regularizer == "covariance" and self._lam_cov == self._lam

    def _factor_mean(self) -> None:
        use_sigma = self.mean_regularizer == "covariance"
        self._mean_solver = SPDSolver(lambda: self._system(self._lam, use_sigma), "KMP mean system K + lam Sigma",
                                       block=self.n_outputs_)
        self._mean_solver.track(self.mu_.reshape(-1))       # alpha = (K + lam Sigma)^-1 mu, kept up to date
        if self._shares_cov():
            self._cov_solver = self._mean_solver
        else:
            self._cov_solver = None
        self._update_alpha()

    def _ensure_cov(self) -> SPDSolver:
        if self._cov_solver is None:
            self._cov_solver = SPDSolver(lambda: self._system(self._lam_cov, True),
                                          "KMP covariance system K + lam_cov Sigma", block=self.n_outputs_)
        self._cov_solver.flush()
        self.jitter_["cov"] = self._cov_solver.jitter
        return self._cov_solver

    def _update_alpha(self) -> None:
        self.alpha_ = self._mean_solver.x.reshape(self.mu_.shape)
        self.jitter_["mean"] = self._mean_solver.jitter
        if self._cov_solver is self._mean_solver:
            self.jitter_["cov"] = self._mean_solver.jitter

    @property
    def n_refactorizations_(self) -> int:
        """Full refactorisations after `fit` (only when the accumulated update rank grows large,
        or a low-rank update is numerically unusable)."""
        n = self._mean_solver.n_refactorizations
        if self._cov_solver is not None and self._cov_solver is not self._mean_solver:
            n += self._cov_solver.n_refactorizations
        return n

    @property
    def _quad_cache(self) -> dict | None:
        """The covariance solver's cached base quadratic blocks (`SPDSolver.base_quad`), if any."""
        return None if self._cov_solver is None else self._cov_solver.quad_cache

    # ================================================================ prediction
    def predict(self, t_query: np.ndarray, return_cov: bool = False):
        """Mean (and covariance) at the query times, Eq. 2.

        Parameters
        ----------
        t_query : array-like, shape (M,)
        return_cov : bool, default False

        Returns
        -------
        mean : ndarray, shape (M, O)
        cov : ndarray, shape (M, O, O)
            Only with ``return_cov=True``.
        """
        check_fitted(self, "alpha_")
        tq = as_finite(t_query, "query times", ndim=(0, 1)).reshape(-1)
        G = self._blocks(tq, self.t_)
        k = self._k_dims
        M = tq.shape[0]
        mean = np.zeros((M, self.n_outputs_))
        for p, row in enumerate(G):
            for q, g in enumerate(row):
                mean[:, p * k:(p + 1) * k] += g @ self.alpha_[:, q * k:(q + 1) * k]
        if not return_cov:
            return mean
        solver = self._ensure_cov()
        O = self.n_outputs_  # noqa: E741
        N = self.t_.shape[0]
        cov = np.empty((M, O, O))
        n = N * O
        chunk = M if M * O * n <= _CACHE_ELEMENTS else _QUERY_CHUNK
        for s in range(0, M, chunk):
            tc = tq[s:s + chunk]
            c = tc.shape[0]
            Ks = self._assemble(tc, self.t_)                       # (c O, N O)
            kss = self._assemble(tc, tc).reshape(c, O, c, O)[np.arange(c), :, np.arange(c), :]   # (c, O, O)
            quad = solver.quad_update(Ks, solver.base_quad(tc, Ks, O, cache=chunk == M), c, O)
            blk = kss - quad
            cov[s:s + c] = (N / self._lam_cov) * 0.5 * (blk + np.swapaxes(blk, 1, 2))
        return mean, cov

    # ================================================================ via-points
    def add_via_points(self, t: np.ndarray, mu: np.ndarray, sigma: np.ndarray,
                       replace_within: float | None = None) -> KMP:
        """Insert via-points / end-points into the reference database and update the factorisation.

        A via-point within half a reference step of an existing time replaces that point (time,
        mean and covariance, as the original KMP's ``kmp_insertPoint``); otherwise it is appended.
        End-points are via-points at the last reference time.

        Parameters
        ----------
        t : array-like, shape (V,)
            Times, within the reference time range (half a step of tolerance).
        mu : array-like, shape (V, O)
        sigma : array-like, shape (V, O, O) (or (O, O), shared)
            Desired covariances (small = pass closely).
        replace_within : float, optional
            A via-point closer than this (units of t) to an existing reference time replaces it.
            Default: half the reference step ``ref_step_ / 2``. 0 always appends.

        Returns
        -------
        self
        """
        check_fitted(self, "alpha_")
        tv, muv, sv = check_database(t, mu, sigma, "via-point")
        if muv.shape[1] != self.n_outputs_:
            raise LearningInputError(f"via-points have {muv.shape[1]} dimensions, the reference {self.n_outputs_}")
        lo, hi = self.t_range_
        tol = 0.5 * self.ref_step_
        out = (tv < lo - tol) | (tv > hi + tol)
        if np.any(out):
            raise LearningInputError(
                f"via-point time {float(tv[np.argmax(out)]):g} lies outside the reference time range "
                f"[{lo:g}, {hi:g}]")
        radius = tol if replace_within is None else float(replace_within)
        if not np.isfinite(radius) or radius < 0:
            raise LearningInputError(f"replace_within must be >= 0, got {replace_within!r}")
        for j in range(tv.shape[0]):
            self._insert_one(float(tv[j]), muv[j], sv[j], radius)
        self._update_alpha()
        return self

    def _solvers(self) -> list[tuple[SPDSolver, float, bool]]:
        out = [(self._mean_solver, self._lam, self.mean_regularizer == "covariance")]
        if self._cov_solver is not None and self._cov_solver is not self._mean_solver:
            out.append((self._cov_solver, self._lam_cov, True))
        return out

    def _insert_one(self, tv: float, muv: np.ndarray, sv: np.ndarray, radius: float) -> None:
        O = self.n_outputs_  # noqa: E741
        N = self.t_.shape[0]
        dist = np.abs(self.t_ - tv)
        i = int(np.argmin(dist))
        if dist[i] < radius:
            # replace point i: its block row/column of K changes (new time) and its diagonal block
            # (new covariance): Delta = E_i R' + R'^T E_i^T = U Cw U^T, rank 2 O
            t_old, s_old, mu_old = self.t_.copy(), self.sigma_[i].copy(), self.mu_[i].copy()
            t_new = t_old.copy()
            t_new[i] = tv
            r_k = self._assemble(np.array([tv]), t_new) - self._assemble(np.array([t_old[i]]), t_old)
            self.t_[i], self.mu_[i], self.sigma_[i] = tv, muv, sv
            db = np.zeros(N * O)
            db[i * O:(i + 1) * O] = muv - mu_old
            Ei = np.zeros((N * O, O))
            Ei[i * O:(i + 1) * O] = np.eye(O)
            Cw = np.block([[np.zeros((O, O)), np.eye(O)], [np.eye(O), np.zeros((O, O))]])
            for solver, lam, use_sigma in self._solvers():
                R = r_k.copy()
                if use_sigma:
                    R[:, i * O:(i + 1) * O] += lam * (sv - s_old)
                if not np.any(R):
                    if solver.b is not None and np.any(db):   # only the mean moved
                        solver.woodbury(np.zeros((N * O, 0)), np.zeros((0, 0)), db=db)
                    continue
                R[:, i * O:(i + 1) * O] *= 0.5
                solver.woodbury(np.concatenate([Ei, R.T], axis=1), Cw, db=db)
        else:
            tt = np.array([tv])
            B = self._assemble(self.t_, tt)                       # (N O, O)
            Kvv = self._assemble(tt, tt)
            self.t_ = np.append(self.t_, tv)
            self.mu_ = np.concatenate([self.mu_, muv[None]], axis=0)
            self.sigma_ = np.concatenate([self.sigma_, sv[None]], axis=0)
            for solver, lam, use_sigma in self._solvers():
                solver.border(B, Kvv + lam * (sv if use_sigma else np.eye(O)), g=muv)
        self.n_via_points_ += 1


__all__ = ["KMP", "fuse"]
