"""Cholesky-factored SPD systems with low-rank updates, the linear algebra under KMP (Eq. 2).

KMP solves ``(K + lam Sigma) x = b`` for the block kernel matrix of its reference database
(`ks_cli.learning.kmp`). The systems are solved with Cholesky factors (computed once per lambda
and reused for every prediction; jitter is added only when the factorisation fails, and
reported), never with an explicit inverse. Via-points change the database; `SPDSolver` then
updates the factorisation instead of refactoring: an appended point borders the factor (O new
rows), a replaced point is a symmetric rank-2O change of its block row and column, applied with
the Woodbury identity on the stored factor; both cost O((NO)^2 O).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve, lu_factor, lu_solve, solve_triangular

from ks_cli.learning._validation import LearningInputError

_JITTER_START = 1e-12   # relative to the mean diagonal
_JITTER_MAX = 1e-6


def factor_spd(build: Callable[[], np.ndarray], what: str) -> tuple[np.ndarray, float]:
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


def chol_small(S: np.ndarray, what: str) -> tuple[np.ndarray, float]:
    """`factor_spd` of a small matrix, symmetrised first (the bordered blocks)."""
    S = 0.5 * (S + S.T)
    return factor_spd(lambda: S.copy(), what)


class SPDSolver:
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
        self.quad_cache: dict | None = None   # see `base_quad`
        self._factor()

    def _factor(self) -> None:
        self.L, self.jitter = factor_spd(self.build, self.what)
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
            Ls, jit = chol_small(C - W.T @ W, f"{self.what} (bordered block)")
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
            Ls, jit = chol_small(C - B.T @ Z, f"{self.what} (bordered block)")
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

    def base_quad(self, tq: np.ndarray, Ks: np.ndarray, O: int, cache: bool) -> np.ndarray:  # noqa: E741
        """Diagonal blocks of ``k0 A_base^-1 k0^T`` for the base columns k0 = Ks[:, :n0], shape (M, O, O).

        ``Ks`` (M O, n) is the query cross-kernel; ``cache`` keeps the result for the next call.

        From scratch this is one triangular solve with M O right-hand sides (O((N O)^2 M O)). When
        the same query times were predicted before on the same base factor, the cached blocks are
        corrected for the base columns whose kernel changed since (reference points replaced by
        via-points at another time), at O((N O)^2 r) for r changed columns.
        """
        M, n0 = tq.shape[0], self.n0
        K0 = Ks[:, :n0]
        c = self.quad_cache
        if (c is not None and c["version"] == self.version
                and c["tq"].shape == tq.shape and np.array_equal(c["tq"], tq)):
            D = K0 - c["Ks"]
            cols = np.flatnonzero(np.any(D != 0.0, axis=0))
            Q = c["Q"].copy()
            if cols.size:
                r = cols.size
                E = np.zeros((n0, r))
                E[cols, np.arange(r)] = 1.0
                G = cho_solve((self.L, True), E, check_finite=False)      # A_base^-1 E_R, (n0, r)
                DR = D[:, cols].reshape(M, O, r)
                kG = (c["Ks"] @ G).reshape(M, O, r)
                DG = (D[:, cols] @ G[cols, :]).reshape(M, O, r)
                Q += (np.einsum("mar,mbr->mab", kG, DR) + np.einsum("mar,mbr->mab", DR, kG)
                      + np.einsum("mar,mbr->mab", DG, DR))
            return Q
        V = solve_triangular(self.L, K0.T, lower=True, check_finite=False).reshape(n0, M, O)
        Q = np.einsum("nma,nmb->mab", V, V)
        if cache:
            self.quad_cache = {"version": self.version, "tq": tq.copy(), "Ks": K0.copy(), "Q": Q.copy()}
        return Q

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


__all__ = ["SPDSolver", "chol_small", "factor_spd"]
