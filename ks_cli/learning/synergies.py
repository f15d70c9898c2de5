"""Postural synergies: PCA of the configuration matrix about the nominal posture (Eq. 1).

The configuration matrix ``C`` stacks every recorded posture minus the nominal posture
``theta_0`` (one row per frame of every demonstration, ``NOTES.md`` step 2). Its right singular
vectors are the synergies; the synergy matrix ``E`` (J x k) keeps the fewest of them whose
cumulative share of ``||C||_F^2`` reaches ``variance_threshold``. With ``nominal`` equal to the
mean posture this is ordinary PCA; with the hand's ``theta_0`` (the default of ``ks fit``) the
"explained variance" is the share of the second moment about ``theta_0``, which is what Eq. 1
reconstructs.

Coefficients: ``e = pinv(E) (theta - theta_0)`` (Eq. 1); back to joints ``theta = E e + theta_0``.
"""

from __future__ import annotations

import numpy as np

from ks_cli.learning._validation import LearningInputError, as_finite, check_fitted


class Synergies:
    """PCA synergies about a nominal posture.

    Parameters
    ----------
    variance_threshold : float, default 0.85
        Keep the fewest synergies whose cumulative explained variance ratio is >= this (0 < v <= 1).
    n_synergies : int, optional
        Keep exactly this many synergies (overrides ``variance_threshold``); at most J.

    Attributes
    ----------
    matrix_ : ndarray, shape (J, k)
        The synergy matrix E (orthonormal columns, sign fixed so each column's largest entry is positive).
    nominal_ : ndarray, shape (J,)
        theta_0 used to build C.
    explained_variance_ratio_ : ndarray, shape (k,)
        Share of ``||C||_F^2`` carried by each kept synergy.
    explained_variance_ratio_all_ : ndarray, shape (min(n, J),)
        The same for every component (the full spectrum).
    singular_values_ : ndarray, shape (min(n, J),)
    n_synergies_ : int
    """

    def __init__(self, variance_threshold: float = 0.85, n_synergies: int | None = None) -> None:
        self.variance_threshold = variance_threshold
        self.n_synergies = n_synergies

    # ------------------------------------------------------------------ fitting
    def fit(self, postures: np.ndarray, nominal: np.ndarray | None = None) -> Synergies:
        """Fit the synergies.

        Parameters
        ----------
        postures : array-like, shape (n, J)
            Joint angles (rad), one posture per row (every frame of every demonstration).
        nominal : array-like, shape (J,), optional
            theta_0 (rad). Default: the mean posture (ordinary PCA).

        Returns
        -------
        self
        """
        X = as_finite(postures, "postures", ndim=2)
        n, J = X.shape
        if n < 2:
            raise LearningInputError(f"synergies need at least 2 postures, got {n}")
        if J < 1:
            raise LearningInputError("postures have no joints")
        theta0 = X.mean(axis=0) if nominal is None else as_finite(nominal, "nominal", ndim=1)
        if theta0.shape != (J,):
            raise LearningInputError(f"nominal posture has {theta0.size} values for {J} joints")
        vt = float(self.variance_threshold)
        if not (0.0 < vt <= 1.0) or not np.isfinite(vt):
            raise LearningInputError(f"variance_threshold must be in (0, 1], got {self.variance_threshold!r}")
        if self.n_synergies is not None:
            k_req = int(self.n_synergies)
            if k_req < 1:
                raise LearningInputError(f"n_synergies must be >= 1, got {self.n_synergies!r}")
            if k_req > J:
                raise LearningInputError(f"n_synergies={k_req} is more than the {J} joints")
            if k_req > n:
                raise LearningInputError(f"n_synergies={k_req} is more than the {n} postures")
        C = X - theta0
        _, s, vh = np.linalg.svd(C, full_matrices=False)
        total = float(np.sum(s**2))
        if total <= 0.0:
            raise LearningInputError("postures do not vary about the nominal posture (all equal to it)")
        ratio = s**2 / total
        if self.n_synergies is not None:
            k = int(self.n_synergies)
        else:
            cum = np.cumsum(ratio)
            k = int(np.searchsorted(cum, vt - 1e-12) + 1)
            k = min(k, s.size)
        E = vh[:k].T.copy()
        # deterministic signs: the largest-magnitude entry of each synergy is positive
        idx = np.argmax(np.abs(E), axis=0)
        signs = np.sign(E[idx, np.arange(k)])
        signs[signs == 0] = 1.0
        E *= signs
        self.matrix_ = E
        self.nominal_ = theta0.copy()
        self.singular_values_ = s
        self.explained_variance_ratio_all_ = ratio
        self.explained_variance_ratio_ = ratio[:k].copy()
        self.n_synergies_ = k
        self.n_joints_ = J
        self._pinv = np.linalg.pinv(E)
        return self

    @classmethod
    def from_params(cls, matrix: np.ndarray, nominal: np.ndarray,
                    explained_variance_ratio: np.ndarray | None = None,
                    variance_threshold: float = 0.85) -> Synergies:
        """Rebuild fitted synergies from a stored synergy matrix E (J, k) and theta_0 (J,)."""
        E = as_finite(matrix, "synergy matrix", ndim=2)
        theta0 = as_finite(nominal, "nominal", ndim=1)
        if theta0.shape[0] != E.shape[0]:
            raise LearningInputError(f"nominal posture has {theta0.size} values for {E.shape[0]} joints")
        obj = cls(variance_threshold=variance_threshold, n_synergies=E.shape[1])
        obj.matrix_ = E.copy()
        obj.nominal_ = theta0.copy()
        obj.n_synergies_ = E.shape[1]
        obj.n_joints_ = E.shape[0]
        evr = (np.full(E.shape[1], np.nan) if explained_variance_ratio is None
               else np.asarray(explained_variance_ratio, dtype=float).reshape(-1))
        obj.explained_variance_ratio_all_ = evr
        obj.explained_variance_ratio_ = evr[: E.shape[1]].copy()
        obj.singular_values_ = np.full(evr.shape, np.nan)
        obj._pinv = np.linalg.pinv(E)
        return obj

    # ------------------------------------------------------------------ mapping
    def transform(self, postures: np.ndarray) -> np.ndarray:
        """Synergy coefficients ``e = pinv(E) (theta - theta_0)`` (Eq. 1).

        Parameters
        ----------
        postures : array-like, shape (n, J) or (J,)

        Returns
        -------
        ndarray, shape (n, k) (or (k,) for one posture)
        """
        check_fitted(self, "matrix_")
        X = as_finite(postures, "postures", ndim=(1, 2))
        if X.shape[-1] != self.n_joints_:
            raise LearningInputError(f"postures have {X.shape[-1]} joints, the synergies {self.n_joints_}")
        return (X - self.nominal_) @ self._pinv.T

    def inverse_transform(self, e: np.ndarray) -> np.ndarray:
        """Joint angles ``theta = E e + theta_0``.

        Parameters
        ----------
        e : array-like, shape (n, k) or (k,)

        Returns
        -------
        ndarray, shape (n, J) (or (J,))
        """
        check_fitted(self, "matrix_")
        Z = as_finite(e, "synergy coefficients", ndim=(1, 2))
        if Z.shape[-1] != self.n_synergies_:
            raise LearningInputError(f"coefficients have {Z.shape[-1]} values, the synergies {self.n_synergies_}")
        return Z @ self.matrix_.T + self.nominal_

    def fit_transform(self, postures: np.ndarray, nominal: np.ndarray | None = None) -> np.ndarray:
        """``fit(postures, nominal).transform(postures)``."""
        return self.fit(postures, nominal).transform(postures)


__all__ = ["Synergies"]
