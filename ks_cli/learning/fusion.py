"""Fusion of several reference databases with priorities: the paper's Eq. 3.

Where two references compete for the same time span (for instance a demonstrated reference and
an adapted one), KMP's Eq. 3 fuses them point by point into one database as a product of
Gaussians weighted by priorities; the fused database is then given to `ks_cli.learning.kmp.KMP`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ks_cli.learning._validation import LearningInputError, as_finite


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


__all__ = ["fuse"]
