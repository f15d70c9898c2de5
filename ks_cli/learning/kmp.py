"""Kernelized movement primitives (Huang et al., IJRR 2019; the paper's Eqs. 2 and 3).

Reference database: ``N`` points ``(t_n, mu_n (O,), Sigma_n (O, O))`` (from GMR). With the
block kernel matrix ``K`` (NO x NO, block (i, j) = ``k(t_i, t_j) I``, or its position/velocity
extension) and the block-diagonal ``Sigma``, Eq. 2 reads

* mean ``E[xi(t*)] = k* (K + lam Sigma)^-1 mu`` (``mean_regularizer="covariance"``, the
  original KMP; ``"identity"`` uses ``lam I``, the paper's printed form);
* covariance ``D[xi(t*)] = (N / lam_cov) (k(t*, t*) - k* (K + lam_cov Sigma)^-1 k*^T)``.

With ``with_velocity=True`` the outputs are ``[e, de/dt]`` (O = 2k) and the kernel is extended
by finite differences with step ``dt`` exactly as the original KMP code (``kernel_extend``):
``k_pv = (k(t, t'+dt) - k(t, t')) / dt``, ``k_vp = (k(t+dt, t') - k(t, t')) / dt``,
``k_vv = (k(t+dt, t'+dt) - k(t+dt, t') - k(t, t'+dt) + k(t, t')) / dt^2``.
The exponential kernel is not differentiable at zero lag, so its ``k_vv`` grows like
``2 s2 / (l dt)`` on the diagonal and the system becomes white-noise-like and ill-conditioned:
`KMP` refuses ``kernel="exponential"`` with ``with_velocity=True``.

Numerics: the SPD systems are solved with Cholesky factors (computed once per lambda, reused
for every prediction; jitter is added only when the factorisation fails, and recorded in
``jitter_``), never with an explicit inverse. Via-points (`KMP.add_via_points`) update the
factorisation instead of refactoring: an appended point borders the factor (O new rows), a
replaced point is a symmetric rank-2O change of its block row and column applied with the
Woodbury identity on the stored factor; both cost O((NO)^2 O).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve, lu_factor, lu_solve, solve_triangular

from ks_cli.learning._validation import LearningInputError, as_finite, check_fitted, positive
from ks_cli.learning.kernels import KERNEL_NAMES, get_kernel

_JITTER_START = 1e-12   # relative to the mean diagonal
_JITTER_MAX = 1e-6
_QUERY_CHUNK = 256
_CACHE_ELEMENTS = 3e7   # query cross-kernels up to this size are predicted in one block and cached


def _factor_spd(build: Callable[[], np.ndarray], what: str) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of the SPD matrix returned by ``build()``; jitter only on failure.

    Returns the factor (stored in the array ``build`` returned) and the absolute jitter added
    to the diagonal (0.0 when none was needed).
    """
    A = build()
    try:
        c, _ = cho_factor(A, lower=True, overwrite_a=True, check_finite=False)
        return c, 0.0
    except LinAlgError:
        pass
    A = build()
    scale = float(np.mean(np.diag(A))) if A.size else 1.0
    scale = scale if scale > 0 else 1.0
    rel = _JITTER_START
    while rel <= _JITTER_MAX * (1 + 1e-9):
        A = build()
        A.flat[:: A.shape[0] + 1] += rel * scale
        try:
            c, _ = cho_factor(A, lower=True, overwrite_a=True, check_finite=False)
        except LinAlgError:
            rel *= 10.0
            continue
        warnings.warn(f"{what}: Cholesky needed a jitter of {rel * scale:.3g} on the diagonal "
                      f"({rel:.0e} of its mean); recorded in jitter_", RuntimeWarning, stacklevel=3)
        return c, rel * scale
    raise LearningInputError(
        f"{what} is not positive definite even with a jitter of {_JITTER_MAX:g} of its diagonal; "
        "increase lam, the reference covariances or the length scale, or remove duplicate times")


def _chol_small(S: np.ndarray, what: str) -> tuple[np.ndarray, float]:
    S = 0.5 * (S + S.T)
    return _factor_spd(lambda: S.copy(), what)


class _SPDSolver:
    """Solves ``A x = b`` for SPD ``A`` = a Cholesky-factored base plus a chain of low-rank updates.

    Updates (each applied with one multi-right-hand-side solve at the previous level, so a solve
    costs the two triangular solves of the base factor plus O(n r) per update):

    * ``border``: append m rows/columns ``[[A, B], [B^T, C]]``. With no update applied yet this
      borders the Cholesky factor itself ``L' = [[L, 0], [W^T, chol(C - W^T W)]]``, W = L^-1 B.
    * ``woodbury``: ``A + U Cw U^T`` (rank r, ``Cw^-1 = Cw``), applied with the Woodbury identity.

    Updates are queued and applied at the next solve (a covariance system nobody queries costs
    nothing), except when a right-hand side is tracked (`track`): then its solution ``x`` is
    updated at once from the same solves. If an update is numerically unusable, or the
    accumulated update rank exceeds ``max(8 m_block, n / 4)``, the matrix is rebuilt from
    ``build()`` (which reads the current database) and refactored (``n_refactorizations``).
    """

    def __init__(self, build: Callable[[], np.ndarray], what: str, block: int = 1) -> None:
        self.what = what
        self.build = build
        self.block = block
        self.n_refactorizations = 0
        self.b: np.ndarray | None = None
        self.x: np.ndarray | None = None
        self._factor()

    def _factor(self) -> None:
        self.L, self.jitter = _factor_spd(self.build, self.what)
        self.n0 = self.n = self.L.shape[0]
        self.ops: list[tuple] = []
        self.pending: list[tuple] = []
        self.update_rank = 0
        self.version = getattr(self, "version", -1) + 1     # bumped whenever the base factor L changes
        if self.b is not None:
            self.x = cho_solve((self.L, True), self.b, check_finite=False)

    def track(self, b: np.ndarray) -> np.ndarray:
        """Keep ``x = A^-1 b`` up to date through every later update; returns x."""
        self.flush()
        self.b = np.array(b, dtype=float)
        self.x = self.solve(self.b)
        return self.x

    # ---------------------------------------------------------------- solves
    def _solve(self, level: int, b: np.ndarray) -> np.ndarray:
        if level == 0:
            return cho_solve((self.L, True), b, check_finite=False)
        op = self.ops[level - 1]
        if op[0] == "border":
            _, n_prev, Z, Ls = op
            f, g = b[:n_prev], b[n_prev:]
            x0 = self._solve(level - 1, f)
            y = cho_solve((Ls, True), g - Z.T @ f, check_finite=False)
            return np.concatenate([x0 - Z @ y, y], axis=0)
        _, U, Z, cap, Cw = op
        x0 = self._solve(level - 1, b)
        return x0 - Z @ lu_solve(cap, Cw @ (U.T @ x0), check_finite=False)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``A^-1 b`` for b of shape (n,) or (n, r)."""
        self.flush()
        return self._solve(len(self.ops), b)

    # ---------------------------------------------------------------- updates
    def border(self, B: np.ndarray, C: np.ndarray, g: np.ndarray | None = None) -> None:
        """Append rows/columns: the new matrix is ``[[A, B], [B^T, C]]``; B (n, m), C (m, m).

        ``g`` (m,) extends the tracked right-hand side."""
        self.pending.append(("border", B, C, g))
        self.update_rank += C.shape[0]
        if self.b is not None:
            self.flush()

    def woodbury(self, U: np.ndarray, Cw: np.ndarray, db: np.ndarray | None = None) -> None:
        """The new matrix is ``A + U Cw U^T``; U (n, r), Cw (r, r) symmetric.

        ``db`` (n,) is the change of the tracked right-hand side."""
        self.pending.append(("woodbury", U, Cw, db))
        self.update_rank += U.shape[1]
        if self.b is not None:
            self.flush()

    def flush(self) -> None:
        """Apply the queued updates (or refactor when they are too many or unusable)."""
        if not self.pending:
            return
        pending, self.pending = self.pending, []
        if self.update_rank > max(8 * self.block, (self.n + sum(p[2].shape[0] for p in pending if p[0] == "border"))
                                  // 4):
            self._rebuild(pending)
            return
        try:
            for op in pending:
                (self._apply_border if op[0] == "border" else self._apply_woodbury)(*op[1:])
        except LinAlgError:
            self._rebuild(pending)

    def _rebuild(self, pending: list[tuple]) -> None:
        if self.b is not None:
            for op in pending:   # the tracked right-hand side follows the database
                if op[0] == "border":
                    self.b = np.concatenate([self.b, op[3]])
                elif op[3] is not None:
                    self.b = self.b + op[3]
        self.n_refactorizations += 1
        self._factor()

    def _apply_border(self, B: np.ndarray, C: np.ndarray, g: np.ndarray | None) -> None:
        m = C.shape[0]
        n = self.n
        if not self.ops:
            W = solve_triangular(self.L, B, lower=True, check_finite=False)
            Ls, jit = _chol_small(C - W.T @ W, f"{self.what} (bordered block)")
            if self.b is not None:
                y = cho_solve((Ls, True), g - B.T @ self.x, check_finite=False)
                top = self.x - solve_triangular(self.L, W @ y, lower=True, trans="T", check_finite=False)
            self.jitter = max(self.jitter, jit)
            L = np.zeros((n + m, n + m))
            L[:n, :n] = np.tril(self.L)
            L[n:, :n] = W.T
            L[n:, n:] = np.tril(Ls)
            self.L = L
            self.n0 = self.n = n + m
            self.version += 1
        else:
            Z = self._solve(len(self.ops), B)
            Ls, jit = _chol_small(C - B.T @ Z, f"{self.what} (bordered block)")
            self.jitter = max(self.jitter, jit)
            if self.b is not None:
                y = cho_solve((Ls, True), g - Z.T @ self.b, check_finite=False)
                top = self.x - Z @ y
            self.ops.append(("border", n, Z, Ls))
            self.n += m
        if self.b is not None:
            self.b = np.concatenate([self.b, g])
            self.x = np.concatenate([top, y])

    def _apply_woodbury(self, U: np.ndarray, Cw: np.ndarray, db: np.ndarray | None) -> None:
        r = U.shape[1]
        track = self.b is not None
        if r == 0:              # the matrix is unchanged: only the tracked right-hand side moved
            if track and db is not None:
                self.x = self.x + self._solve(len(self.ops), db)
                self.b = self.b + db
            return
        rhs = np.column_stack([U, db]) if track and db is not None else U
        Zx = self._solve(len(self.ops), rhs)
        Z = Zx[:, :r]
        cap = lu_factor(np.eye(r) + Cw @ (U.T @ Z), check_finite=False)
        if not np.all(np.isfinite(cap[0])) or np.min(np.abs(np.diag(cap[0]))) == 0.0:
            raise LinAlgError("singular Woodbury capacitance")
        self.ops.append(("woodbury", U, Z, cap, Cw))
        if track:
            x0 = self.x + Zx[:, r] if db is not None else self.x
            self.x = x0 - Z @ lu_solve(cap, Cw @ (U.T @ x0), check_finite=False)
            if db is not None:
                self.b = self.b + db

    def quad_update(self, Kc: np.ndarray, Q: np.ndarray, M: int, O: int) -> np.ndarray:  # noqa: E741
        """Add the applied updates to base-level quadratic blocks (call `flush` first).

        Given ``Q`` (M, O, O), the diagonal O x O blocks of ``Kc[:, :n0] A_base^-1 Kc[:, :n0]^T``,
        return those of ``Kc A^-1 Kc^T`` for the current (updated) matrix A; Kc (M O, n).
        Woodbury levels subtract ``(k Z) cap^-1 Cw (k Z)^T``, bordered levels add
        ``(k_f Z - k_g) S^-1 (k_f Z - k_g)^T``; each costs O(M O n r).
        """
        n_cur = self.n0
        for op in self.ops:
            if op[0] == "border":
                _, n_prev, Z, Ls = op
                m = Ls.shape[0]
                W = Kc[:, :n_prev] @ Z - Kc[:, n_prev:n_prev + m]          # (M O, m)
                Y = cho_solve((Ls, True), W.T, check_finite=False)          # (m, M O)
                Q = Q + np.einsum("mar,rmb->mab", W.reshape(M, O, m), Y.reshape(m, M, O))
                n_cur = n_prev + m
            else:
                _, U, Z, cap, Cw = op
                r = Z.shape[1]
                kz = Kc[:, :n_cur] @ Z                                       # (M O, r)
                Y = lu_solve(cap, Cw @ kz.T, check_finite=False)             # (r, M O)
                Q = Q - np.einsum("mar,rmb->mab", kz.reshape(M, O, r), Y.reshape(r, M, O))
        return Q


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
    def _k(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self._kfun(a, b, **self._kp)

    def _blocks(self, t1: np.ndarray, t2: np.ndarray) -> list[list[np.ndarray]]:
        """Scalar Gram blocks G[p][q] (n1, n2), p, q in {position, velocity}.

        The kernels are stationary, so ``k(t + dt, t' + dt) = k(t, t')`` and the four
        finite-difference blocks of the original ``kernel_extend`` need three evaluations.
        """
        k00 = self._k(t1, t2)
        if not self.with_velocity:
            return [[k00]]
        dt = self._dt
        k_a = self._k(t1, t2 + dt)        # lag d - dt
        k_b = self._k(t1 + dt, t2)        # lag d + dt
        k01 = (k_a - k00) / dt
        k10 = (k_b - k00) / dt
        k11 = (2.0 * k00 - k_b - k_a) / (dt * dt)
        return [[k00, k01], [k10, k11]]

    def _assemble(self, t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
        """Full block kernel matrix, shape (n1 O, n2 O), point-major ordering."""
        G = self._blocks(t1, t2)
        O, k = self.n_outputs_, self._k_dims  # noqa: E741
        n1, n2 = t1.shape[0], t2.shape[0]
        K4 = np.zeros((n1, O, n2, O))
        for p, row in enumerate(G):
            for q, g in enumerate(row):
                for d in range(k):
                    K4[:, p * k + d, :, q * k + d] = g
        return K4.reshape(n1 * O, n2 * O)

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

    # ================================================================ fitting
    def _check_database(self, t, mu, sigma, what: str):
        t = as_finite(t, f"{what} times", ndim=(0, 1)).reshape(-1)
        mu = as_finite(mu, f"{what} means", ndim=(1, 2))
        if mu.ndim == 1:
            mu = mu[None, :] if t.size == 1 else mu[:, None]
        N = t.shape[0]
        if N == 0:
            raise LearningInputError(f"{what} has no points")
        if mu.shape[0] != N:
            raise LearningInputError(f"{what}: {N} times but {mu.shape[0]} means")
        O = mu.shape[1]  # noqa: E741
        sigma = as_finite(sigma, f"{what} covariances", ndim=(2, 3))
        if sigma.ndim == 2:
            sigma = np.broadcast_to(sigma, (N, O, O)).copy()
        if sigma.shape != (N, O, O):
            raise LearningInputError(f"{what} covariances have shape {sigma.shape}, expected {(N, O, O)}")
        if not np.allclose(sigma, np.swapaxes(sigma, 1, 2), rtol=1e-8, atol=1e-12):
            raise LearningInputError(f"{what} covariances are not symmetric")
        sigma = 0.5 * (sigma + np.swapaxes(sigma, 1, 2))
        return t, mu, sigma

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
        t, mu, sigma = self._check_database(t, mu, sigma, "reference")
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
        self._quad_cache = None
        self._factor_mean()
        return self

    def _shares_cov(self) -> bool:
        return self.mean_regularizer == "covariance" and self._lam_cov == self._lam

    def _factor_mean(self) -> None:
        use_sigma = self.mean_regularizer == "covariance"
        self._mean_solver = _SPDSolver(lambda: self._system(self._lam, use_sigma), "KMP mean system K + lam Sigma",
                                       block=self.n_outputs_)
        self._mean_solver.track(self.mu_.reshape(-1))       # alpha = (K + lam Sigma)^-1 mu, kept up to date
        if self._shares_cov():
            self._cov_solver = self._mean_solver
        else:
            self._cov_solver = None
        self._update_alpha()

    def _ensure_cov(self) -> _SPDSolver:
        if self._cov_solver is None:
            self._cov_solver = _SPDSolver(lambda: self._system(self._lam_cov, True),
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
            quad = solver.quad_update(Ks, self._base_quad(solver, tc, Ks, cache=chunk == M), c, O)
            blk = kss - quad
            cov[s:s + c] = (N / self._lam_cov) * 0.5 * (blk + np.swapaxes(blk, 1, 2))
        return mean, cov

    def _base_quad(self, solver: _SPDSolver, tq: np.ndarray, Ks: np.ndarray, cache: bool) -> np.ndarray:
        """Diagonal blocks of ``k0 A_base^-1 k0^T`` for the base columns k0 = Ks[:, :n0], shape (M, O, O).

        From scratch this is one triangular solve with M O right-hand sides (O((N O)^2 M O)). When
        the same query times were predicted before on the same base factor, the cached blocks are
        corrected for the base columns whose kernel changed since (reference points replaced by
        via-points at another time), at O((N O)^2 r) for r changed columns.
        """
        M, O, n0 = tq.shape[0], self.n_outputs_, solver.n0  # noqa: E741
        K0 = Ks[:, :n0]
        c = self._quad_cache
        if (c is not None and c["solver"] is solver and c["version"] == solver.version
                and c["tq"].shape == tq.shape and np.array_equal(c["tq"], tq)):
            D = K0 - c["Ks"]
            cols = np.flatnonzero(np.any(D != 0.0, axis=0))
            Q = c["Q"].copy()
            if cols.size:
                r = cols.size
                E = np.zeros((n0, r))
                E[cols, np.arange(r)] = 1.0
                G = cho_solve((solver.L, True), E, check_finite=False)      # A_base^-1 E_R, (n0, r)
                DR = D[:, cols].reshape(M, O, r)
                kG = (c["Ks"] @ G).reshape(M, O, r)
                DG = (D[:, cols] @ G[cols, :]).reshape(M, O, r)
                Q += (np.einsum("mar,mbr->mab", kG, DR) + np.einsum("mar,mbr->mab", DR, kG)
                      + np.einsum("mar,mbr->mab", DG, DR))
            return Q
        V = solve_triangular(solver.L, K0.T, lower=True, check_finite=False).reshape(n0, M, O)
        Q = np.einsum("nma,nmb->mab", V, V)
        if cache:
            self._quad_cache = {"solver": solver, "version": solver.version, "tq": tq.copy(), "Ks": K0.copy(),
                                "Q": Q.copy()}
        return Q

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
        tv, muv, sv = self._check_database(t, mu, sigma, "via-point")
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

    def _solvers(self) -> list[tuple[_SPDSolver, float, bool]]:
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


# ==================================================================== Eq. 3
def fuse(references: Sequence[tuple[np.ndarray, np.ndarray]],
         priorities: Sequence[np.ndarray | float]) -> tuple[np.ndarray, np.ndarray]:
    """Product of Gaussians over several reference databases with priorities (Eq. 3).

    ``Sigma = (sum_d P_d)^-1``, ``mu = Sigma sum_d P_d mu_d`` with the prioritised precision
    ``P_d = Y_d^(1/2) Sigma_d^-1 Y_d^(1/2)``, ``Y_d = diag(gamma_d)``. For a scalar priority per
    point this is exactly the paper's ``Y_d Sigma_d^-1``; the symmetric form keeps the fused
    covariance symmetric with per-dimension priorities. Priorities of 1 give the ordinary product
    of Gaussians (they are not normalised).

    Parameters
    ----------
    references : sequence of (mu (N, O), sigma (N, O, O))
        Reference databases on the same time grid.
    priorities : sequence of float or array-like broadcastable to (N, O)
        Non-negative priorities gamma_d per point and dimension.

    Returns
    -------
    mu : ndarray, shape (N, O)
    sigma : ndarray, shape (N, O, O)
    """
    if len(references) == 0:
        raise LearningInputError("fuse needs at least one reference")
    if len(priorities) != len(references):
        raise LearningInputError(f"{len(references)} references but {len(priorities)} priorities")
    mu0 = as_finite(references[0][0], "reference means", ndim=2)
    N, O = mu0.shape  # noqa: E741
    Lam = np.zeros((N, O, O))
    eta = np.zeros((N, O))
    for j, ((mu, sig), gam) in enumerate(zip(references, priorities)):
        mu = as_finite(mu, f"reference {j} means", ndim=2)
        sig = as_finite(sig, f"reference {j} covariances", ndim=3)
        if mu.shape != (N, O) or sig.shape != (N, O, O):
            raise LearningInputError(f"reference {j} has shapes {mu.shape}, {sig.shape}; expected {(N, O)}, {(N, O, O)}")
        g = as_finite(gam, f"priority {j}")
        try:
            g = np.broadcast_to(g if g.ndim != 1 or g.shape[0] != N or O == N else g[:, None], (N, O))
        except ValueError:
            raise LearningInputError(f"priority {j} of shape {g.shape} does not broadcast to {(N, O)}") from None
        if np.any(g < 0):
            raise LearningInputError(f"priority {j} has negative values")
        try:
            Lc = np.linalg.cholesky(sig)
        except np.linalg.LinAlgError:
            raise LearningInputError(f"reference {j} has a covariance that is not positive definite") from None
        eye = np.broadcast_to(np.eye(O), (N, O, O))
        Linv = np.linalg.solve(Lc, eye)                        # triangular factors of Sigma^-1
        prec = np.einsum("nia,nib->nab", Linv, Linv)           # Sigma^-1 = L^-T L^-1
        sq = np.sqrt(g)
        P = sq[:, :, None] * prec * sq[:, None, :]
        Lam += P
        eta += np.einsum("nab,nb->na", P, mu)
    try:
        Lf = np.linalg.cholesky(Lam)
    except np.linalg.LinAlgError:
        raise LearningInputError("fused precision is singular: some dimension has zero priority everywhere") from None
    y = np.linalg.solve(Lf, eta[..., None])
    mu_f = np.linalg.solve(np.swapaxes(Lf, 1, 2), y)[..., 0]
    Linv = np.linalg.solve(Lf, np.broadcast_to(np.eye(O), (N, O, O)))
    sigma_f = np.einsum("nia,nib->nab", Linv, Linv)
    return mu_f, 0.5 * (sigma_f + np.swapaxes(sigma_f, 1, 2))


__all__ = ["KMP", "fuse"]
