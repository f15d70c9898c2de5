"""Gaussian mixture model (EM, full covariances) and Gaussian mixture regression.

The GMM encodes rows ``[t, e_1 .. e_k]`` (optionally with velocities) of every demonstration;
GMR conditions it on ``t`` and gives the reference trajectory of the paper (Sec. II-A): at
each query time, the mixture's conditional mean and its *total* covariance (the within-component
conditional covariances plus the spread of the component means).

EM is initialised by equal time bins along the first input dimension (``init="time_bins"``, the
habit of the original GMR/KMP code and pbdlib; stable on trajectories) or by k-means++
(``init="kmeans++"``), seeded through ``random_state``. Regularisation ``reg_covar`` is added
to every covariance's diagonal at every M-step (never silently increased).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence

import numpy as np
from scipy.linalg import solve_triangular

from ks_cli.learning._validation import LearningInputError, as_finite, check_fitted

_LOG_2PI = np.log(2.0 * np.pi)


def logsumexp(a: np.ndarray, axis: int = -1, keepdims: bool = False) -> np.ndarray:
    """Stable ``log(sum(exp(a)))`` along ``axis`` (lighter than scipy's for the EM loop)."""
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out if keepdims else np.squeeze(out, axis=axis)


def _chol_batch(covs: np.ndarray, what: str) -> np.ndarray:
    try:
        return np.linalg.cholesky(covs)
    except np.linalg.LinAlgError:
        raise LearningInputError(
            f"{what} is not positive definite; increase reg_covar or use fewer components") from None


def _log_gauss(X: np.ndarray, means: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """log N(x_i; mu_k, L_k L_k^T), shape (n, K). X (n, d), means (K, d), chol (K, d, d)."""
    d = X.shape[1]
    diff = np.swapaxes(X[None, :, :] - means[:, None, :], 1, 2)          # (K, d, n)
    # whitening by the (tiny, d x d) inverse Cholesky factors, batched over components
    eye = np.broadcast_to(np.eye(d), chol.shape)
    Linv = np.stack([solve_triangular(c, e, lower=True, check_finite=False) for c, e in zip(chol, eye)])
    z = Linv @ diff                                                      # (K, d, n)
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)   # (K,)
    return -0.5 * (np.sum(z * z, axis=1).T + logdet[None, :] + d * _LOG_2PI)


class GMM:
    """Gaussian mixture with full covariances, fitted by EM.

    Parameters
    ----------
    n_components : int, default 5
    covariance_type : {"full"}
        Only full covariances (GMR needs the input-output cross-covariances).
    reg_covar : float, default 1e-6
        Added to the diagonal of every covariance (units of the data squared).
    max_iter : int, default 200
    tol : float, default 1e-4
        Convergence threshold on the change of the mean log-likelihood per sample.
    init : {"time_bins", "kmeans++"}, default "time_bins"
    random_state : int or numpy.random.Generator, optional
        Seed of k-means++ (time-bin initialisation is deterministic).

    Attributes
    ----------
    weights_ : ndarray, shape (K,)
    means_ : ndarray, shape (K, d)
    covariances_ : ndarray, shape (K, d, d)
    converged_ : bool
    n_iter_ : int
    lower_bound_ : float
        Mean log-likelihood per sample at the last iteration.
    """

    def __init__(self, n_components: int = 5, covariance_type: str = "full", reg_covar: float = 1e-6,
                 max_iter: int = 200, tol: float = 1e-4, init: str = "time_bins",
                 random_state: int | np.random.Generator | None = None) -> None:
        self.n_components = n_components
        self.covariance_type = covariance_type
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.tol = tol
        self.init = init
        self.random_state = random_state

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_params(cls, weights: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                    **kwargs) -> GMM:
        """A fitted mixture from its parameters: weights (K,), means (K, d), covariances (K, d, d)."""
        w = as_finite(weights, "weights", ndim=1)
        m = as_finite(means, "means", ndim=2)
        c = as_finite(covariances, "covariances", ndim=3)
        K, d = m.shape
        if w.shape != (K,) or c.shape != (K, d, d):
            raise LearningInputError(
                f"GMM parameters disagree: weights {w.shape}, means {m.shape}, covariances {c.shape}")
        if np.any(w < 0) or not np.isclose(w.sum(), 1.0, atol=1e-6):
            raise LearningInputError("GMM weights must be non-negative and sum to 1")
        obj = cls(n_components=K, **kwargs)
        obj.weights_ = w / w.sum()
        obj.means_ = m.copy()
        obj.covariances_ = 0.5 * (c + np.swapaxes(c, 1, 2))
        obj._chol = _chol_batch(obj.covariances_, "a GMM covariance")
        obj.converged_ = True
        obj.n_iter_ = 0
        obj.lower_bound_ = float("nan")
        return obj

    # ----------------------------------------------------------------- fitting
    def _check_params(self, n: int) -> int:
        K = int(self.n_components)
        if K < 1:
            raise LearningInputError(f"n_components must be >= 1, got {self.n_components!r}")
        if self.covariance_type != "full":
            raise LearningInputError(f"covariance_type must be 'full', got {self.covariance_type!r}")
        if not (float(self.reg_covar) >= 0.0):
            raise LearningInputError(f"reg_covar must be >= 0, got {self.reg_covar!r}")
        if self.init not in ("time_bins", "kmeans++"):
            raise LearningInputError(f"init must be 'time_bins' or 'kmeans++', got {self.init!r}")
        if n < K:
            raise LearningInputError(
                f"Expected n_samples >= n_components but got n_samples={n}, n_components={K}; "
                "use fewer components or more (longer) demonstrations")
        return K

    def _init_time_bins(self, X: np.ndarray, K: int) -> np.ndarray:
        t = X[:, 0]
        edges = np.linspace(t.min(), t.max(), K + 1)
        resp = np.zeros((X.shape[0], K))
        idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, K - 1)
        resp[np.arange(X.shape[0]), idx] = 1.0
        # an empty bin takes the samples nearest in time to its centre
        for k in np.flatnonzero(resp.sum(axis=0) == 0):
            centre = 0.5 * (edges[k] + edges[k + 1])
            near = np.argsort(np.abs(t - centre))[: max(2, X.shape[0] // (2 * K))]
            resp[near] = 0.0
            resp[near, k] = 1.0
        return resp

    def _init_kmeanspp(self, X: np.ndarray, K: int, rng: np.random.Generator) -> np.ndarray:
        n = X.shape[0]
        scale = X.std(axis=0)
        scale[scale == 0] = 1.0
        Z = X / scale
        centres = [Z[rng.integers(n)]]
        d2 = np.sum((Z - centres[0]) ** 2, axis=1)
        for _ in range(1, K):
            p = d2 / d2.sum() if d2.sum() > 0 else np.full(n, 1.0 / n)
            centres.append(Z[rng.choice(n, p=p)])
            d2 = np.minimum(d2, np.sum((Z - centres[-1]) ** 2, axis=1))
        C = np.asarray(centres)
        for _ in range(20):  # a few Lloyd iterations
            lab = np.argmin(((Z[:, None, :] - C[None]) ** 2).sum(-1), axis=1)
            for k in range(K):
                if np.any(lab == k):
                    C[k] = Z[lab == k].mean(axis=0)
        lab = np.argmin(((Z[:, None, :] - C[None]) ** 2).sum(-1), axis=1)
        resp = np.zeros((n, K))
        resp[np.arange(n), lab] = 1.0
        return resp

    def _m_step(self, X: np.ndarray, resp: np.ndarray) -> None:
        n, d = X.shape
        nk = resp.sum(axis=0) + 10.0 * np.finfo(float).eps
        means = (resp.T @ X) / nk[:, None]
        diff = X[None, :, :] - means[:, None, :]                               # (K, n, d)
        covs = np.swapaxes(resp.T[:, :, None] * diff, 1, 2) @ diff / nk[:, None, None]
        covs[:, np.arange(d), np.arange(d)] += self.reg_covar
        self.weights_ = nk / nk.sum()
        self.means_ = means
        self.covariances_ = 0.5 * (covs + np.swapaxes(covs, 1, 2))
        self._chol = _chol_batch(self.covariances_, "a GMM covariance")

    def _log_joint(self, X: np.ndarray) -> np.ndarray:
        return _log_gauss(X, self.means_, self._chol) + np.log(self.weights_)

    def fit(self, X: np.ndarray) -> GMM:
        """Fit by EM.

        Parameters
        ----------
        X : array-like, shape (n_samples, d)
            Rows ``[t, e_1 .. e_k]`` (time first for ``init="time_bins"``).

        Returns
        -------
        self
        """
        X = as_finite(X, "GMM data", ndim=2)
        n, d = X.shape
        K = self._check_params(n)
        rng = self.random_state if isinstance(self.random_state, np.random.Generator) else \
            np.random.default_rng(self.random_state)
        resp = self._init_time_bins(X, K) if self.init == "time_bins" else self._init_kmeanspp(X, K, rng)
        self._m_step(X, resp)
        prev = -np.inf
        self.converged_ = False
        n_iter = 0
        for n_iter in range(1, int(self.max_iter) + 1):  # noqa: B007 (n_iter is read after the loop)
            lj = self._log_joint(X)
            norm = logsumexp(lj, axis=1)
            lb = float(norm.mean())
            resp = np.exp(lj - norm[:, None])
            self._m_step(X, resp)
            if abs(lb - prev) < self.tol:
                self.converged_ = True
                prev = lb
                break
            prev = lb
        self.n_iter_ = n_iter
        self.lower_bound_ = prev
        if not self.converged_:
            warnings.warn(f"GMM EM did not converge in {self.max_iter} iterations; increase max_iter or tol",
                          RuntimeWarning, stacklevel=2)
        return self

    # ----------------------------------------------------------------- scoring
    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """Log-density of each row, shape (n,)."""
        check_fitted(self, "means_")
        X = as_finite(X, "X", ndim=2)
        return logsumexp(self._log_joint(X), axis=1)

    def score(self, X: np.ndarray) -> float:
        """Mean log-likelihood per sample."""
        return float(self.score_samples(X).mean())

    def n_parameters(self) -> int:
        """Number of free parameters (weights, means, full covariances)."""
        K, d = self.means_.shape
        return int(K * d * (d + 1) / 2 + K * d + K - 1)

    def bic(self, X: np.ndarray) -> float:
        """Bayesian information criterion ``-2 log L + p log n`` (lower is better)."""
        X = as_finite(X, "X", ndim=2)
        return float(-2.0 * self.score(X) * X.shape[0] + self.n_parameters() * np.log(X.shape[0]))

    def aic(self, X: np.ndarray) -> float:
        """Akaike information criterion ``-2 log L + 2 p``."""
        X = as_finite(X, "X", ndim=2)
        return float(-2.0 * self.score(X) * X.shape[0] + 2 * self.n_parameters())

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Responsibilities, shape (n, K)."""
        check_fitted(self, "means_")
        lj = self._log_joint(as_finite(X, "X", ndim=2))
        return np.exp(lj - logsumexp(lj, axis=1, keepdims=True))

    # ----------------------------------------------------------------- regression
    def regress(self, x_query: np.ndarray, input_dims: Sequence[int] = (0,),
                output_dims: Sequence[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Gaussian mixture regression: the conditional of the mixture on the input dimensions.

        Parameters
        ----------
        x_query : array-like, shape (M,) or (M, d_in)
            Query inputs (e.g. normalised times).
        input_dims : sequence of int, default (0,)
        output_dims : sequence of int, optional
            Default: every dimension not in ``input_dims``.

        Returns
        -------
        mean : ndarray, shape (M, d_out)
            Conditional mean ``sum_k h_k(x) m_k(x)``.
        cov : ndarray, shape (M, d_out, d_out)
            Total conditional covariance ``sum_k h_k (S_k + m_k m_k^T) - mean mean^T``.
        """
        check_fitted(self, "means_")
        d = self.means_.shape[1]
        i_in = np.asarray(list(input_dims), dtype=int)
        i_out = (np.setdiff1d(np.arange(d), i_in) if output_dims is None
                 else np.asarray(list(output_dims), dtype=int))
        if i_in.size == 0 or i_out.size == 0 or np.intersect1d(i_in, i_out).size or \
                i_in.min() < 0 or i_in.max() >= d or i_out.min() < 0 or i_out.max() >= d:
            raise LearningInputError(f"bad input/output dimensions {i_in.tolist()} / {i_out.tolist()} for d={d}")
        Xq = as_finite(x_query, "x_query", ndim=(1, 2))
        if Xq.ndim == 1:
            Xq = Xq[:, None] if i_in.size == 1 else Xq[None, :]
        if Xq.shape[1] != i_in.size:
            raise LearningInputError(f"x_query has {Xq.shape[1]} columns for {i_in.size} input dimensions")
        mu_i = self.means_[:, i_in]                       # (K, di)
        mu_o = self.means_[:, i_out]                      # (K, do)
        S_ii = self.covariances_[:, i_in][:, :, i_in]     # (K, di, di)
        S_oi = self.covariances_[:, i_out][:, :, i_in]    # (K, do, di)
        S_oo = self.covariances_[:, i_out][:, :, i_out]   # (K, do, do)
        L_ii = _chol_batch(S_ii, "a GMM input covariance")
        # regression gains A_k = S_oi S_ii^-1 via two triangular solves per component
        A = np.empty_like(S_oi)
        for k in range(mu_i.shape[0]):
            y = solve_triangular(L_ii[k], S_oi[k].T, lower=True, check_finite=False)
            A[k] = solve_triangular(L_ii[k].T, y, lower=False, check_finite=False).T
        cond_cov = S_oo - np.einsum("koi,kpi->kop", A, S_oi)          # (K, do, do)
        cond_cov = 0.5 * (cond_cov + np.swapaxes(cond_cov, 1, 2))
        logp = _log_gauss(Xq, mu_i, L_ii) + np.log(self.weights_)     # (M, K)
        h = np.exp(logp - logsumexp(logp, axis=1, keepdims=True))     # (M, K)
        diff = Xq[:, None, :] - mu_i[None]                            # (M, K, di)
        m_k = mu_o[None] + np.einsum("koi,mki->mko", A, diff)         # (M, K, do)
        mean = np.einsum("mk,mko->mo", h, m_k)
        second = np.einsum("mk,kop->mop", h, cond_cov) + np.einsum("mk,mko,mkp->mop", h, m_k, m_k)
        cov = second - np.einsum("mo,mp->mop", mean, mean)
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        return mean, cov


def select_n_components(X: np.ndarray, candidates: Iterable[int], criterion: str = "bic",
                        **gmm_kwargs) -> tuple[int, dict[int, float]]:
    """Choose the number of components by an information criterion.

    Parameters
    ----------
    X : array-like, shape (n, d)
    candidates : iterable of int
        Component counts to try (counts above n are skipped).
    criterion : {"bic", "aic"}
    **gmm_kwargs : passed to `GMM` (``reg_covar``, ``init``, ``random_state``, ...).

    Returns
    -------
    best : int
        The candidate with the lowest criterion.
    scores : dict int -> float
        The criterion of every candidate tried.
    """
    if criterion not in ("bic", "aic"):
        raise LearningInputError(f"criterion must be 'bic' or 'aic', got {criterion!r}")
    X = as_finite(X, "GMM data", ndim=2)
    scores: dict[int, float] = {}
    for K in sorted({int(c) for c in candidates}):
        if K < 1 or K > X.shape[0]:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            g = GMM(n_components=K, **gmm_kwargs).fit(X)
        scores[K] = g.bic(X) if criterion == "bic" else g.aic(X)
    if not scores:
        raise LearningInputError(f"no usable component count among the candidates for {X.shape[0]} samples")
    best = min(scores, key=lambda k: (scores[k], k))
    return best, scores


__all__ = ["GMM", "select_n_components"]
