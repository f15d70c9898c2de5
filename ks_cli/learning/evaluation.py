"""Kernel evaluation of Table II / Fig. 4: KMP reproduction and generalisation per kernel.

Protocol (leave-one-object-out, ``NOTES.md``: score against demonstrations the KMP did not see):

For every object class ``o`` (the held-out object):

1. the *training reference* is the GMR of the demonstrations of every other object (a GMM over
   ``[tau, e]`` with the model's component count);
2. a KMP with the kernel under test is fitted on it and *adapted* to ``o`` with points derived
   from ``o``'s demonstrations, the object descriptors that perception + Eq. 7 provide at run
   time: a via-point at ``o``'s mean approach-end time with its mean pre-shape coefficients, one
   at its mean grasp-end time with its mean grasp coefficients ``e_g``, a
   via-point at its mean manipulation-end time with the mean ``e_m`` end coefficients, and an
   end-point at ``tau = 1`` with its mean final coefficients (covariance ``via_var * I``);
3. the adapted prediction is scored with R (Pearson) and rMSE against ``o``'s own GMR reference
   (from the model), over all points and synergies (*held-out* figures);
4. the *training* figures score a KMP fitted on ``o``'s own reference against that reference.

Hyper-parameters (``length_scale``, ``lam``; ``alpha`` for Cauchy) are either given or chosen per
fold by an inner leave-one-object-out over the training objects only (``select="cv"``, lowest
mean rMSE), so the held-out object never influences its own hyper-parameters. The covariance
regulariser ``lam_cov`` only scales the predicted band (not the mean): it is calibrated on the
training reference (`calibrate_lam_cov`) unless given. Table figures are
pooled over all folds (all points of all held-out objects). Positions only (``e``, no velocity)
so that the three kernels are compared on the same task (the exponential kernel has no
velocity extension, see `ks_cli.learning.kmp`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ks_cli.learning._threads import single_threaded
from ks_cli.learning._validation import LearningInputError, positive
from ks_cli.learning.kernels import KERNEL_NAMES
from ks_cli.learning.kmp import KMP
from ks_cli.learning.metrics import pearson_r, rmse
from ks_cli.learning.model import SynergyModel, fit_reference
from ks_cli.learning.trajectories import PHASES

DEFAULT_GRID: dict[str, tuple[float, ...]] = {
    "length_scale": (0.1, 0.3, 1.0),
    "lam": (0.01, 0.1, 1.0),
    "alpha": (0.5, 2.0),
}


@dataclass
class Adaptation:
    """Via-/end-points derived from one object's demonstrations (normalised time, positions only)."""

    t: np.ndarray        # (V,)
    mu: np.ndarray       # (V, k)
    sigma: np.ndarray    # (V, k, k)


@dataclass
class KernelResult:
    """Scores of one kernel over every fold."""

    kernel: str
    objects: list[str]
    params: list[dict[str, float]]            # chosen per fold
    r_heldout: np.ndarray                     # (F,)
    rmse_heldout: np.ndarray                  # (F,)
    r_train: np.ndarray                       # (F,)
    rmse_train: np.ndarray                    # (F,)
    pooled: dict[str, float]                  # R / rMSE pooled over folds (heldout_*, train_*)
    t: np.ndarray                             # (N,)
    actual: np.ndarray                        # (F, N, k) held-out GMR means
    predicted: np.ndarray                     # (F, N, k) adapted KMP means
    predicted_var: np.ndarray                 # (F, N, k) adapted KMP variances
    grid: list[dict[str, float]] = field(default_factory=list)
    cv_scores: np.ndarray | None = None       # (F, G) inner mean rMSE


@dataclass
class KernelEvaluation:
    results: dict[str, KernelResult]
    select: str
    n_components: int
    via_var: float
    objects: list[str]
    config: dict[str, Any] = field(default_factory=dict)


def param_grid(kernel: str, grid: dict[str, Sequence[float]] | None = None) -> list[dict[str, float]]:
    """Cartesian hyper-parameter grid of a kernel (``alpha`` only for Cauchy)."""
    g = dict(DEFAULT_GRID)
    if grid:
        g.update({k: tuple(v) for k, v in grid.items()})
    keys = ["length_scale", "lam"] + (["alpha"] if kernel == "cauchy" else [])
    for k in keys:
        if not g[k]:
            raise LearningInputError(f"the hyper-parameter grid of {k} is empty")
        for v in g[k]:
            positive(v, k)
    return [dict(zip(keys, vals)) for vals in itertools.product(*(g[k] for k in keys))]


def adaptation_points(model: SynergyModel, obj: str, via_var: float) -> Adaptation:
    """Grasp via-point and end-point of ``obj`` from its demonstrations."""
    tr = model.trajectories
    idx = tr.indices([obj])
    k = tr.n_synergies
    gi = PHASES.index("grasp")
    tg = tr.phase_bounds[idx, gi, 1]
    ok = np.isfinite(tg) & np.all(np.isfinite(tr.e_g[idx]), axis=1)
    ts, mus = [], []
    ai = PHASES.index("approach")
    ta = tr.phase_bounds[idx, ai, 1]
    oka = np.isfinite(ta) & (ta > 1e-6)
    if np.any(oka):   # pre-shape: the posture at the end of the approach (aperture before closing)
        ta_mean = float(np.mean(ta[oka]))
        ts.append(ta_mean)
        mus.append(np.mean([[np.interp(ta_mean, tr.tau, tr.e[i, :, j]) for j in range(k)] for i in idx[oka]], axis=0))
    if np.any(ok):
        ts.append(float(np.mean(tg[ok])))
        mus.append(np.mean(tr.e_g[idx][ok], axis=0))
    mi = PHASES.index("manipulate")
    tm = tr.phase_bounds[idx, mi, 1]
    okm = np.isfinite(tm) & np.all(np.isfinite(tr.e_m[idx, 1]), axis=1)
    if np.any(okm) and float(np.mean(tm[okm])) < 1.0 - 1e-6:
        ts.append(float(np.mean(tm[okm])))
        mus.append(np.mean(tr.e_m[idx, 1][okm], axis=0))
    ts.append(1.0)
    mus.append(np.mean(tr.e[idx, -1, :], axis=0))
    V = len(ts)
    return Adaptation(t=np.asarray(ts), mu=np.asarray(mus),
                      sigma=np.broadcast_to(via_var * np.eye(k), (V, k, k)).copy())


LAM_COV_GRID: tuple[float, ...] = tuple(float(x) for x in np.geomspace(1e-3, 1e4, 22))


def calibrate_lam_cov(kernel: str, params: dict[str, float], t: np.ndarray, mu: np.ndarray, sigma: np.ndarray,
                      grid: Sequence[float] = LAM_COV_GRID) -> float:
    """The covariance regulariser whose predicted covariance best matches the reference's own.

    Eq. 2's covariance is ``(N / lam_cov)(k** - k* (K + lam_cov Sigma)^-1 k*^T)``: its scale depends
    on ``lam_cov``. The value returned minimises ``|median_n log(tr D_n / tr Sigma_n)|`` on the
    reference points themselves (training data only), so the predicted band has the size of the
    demonstrations' spread.
    """
    tr_ref = np.trace(sigma, axis1=1, axis2=2)
    best, best_err = float(grid[0]), np.inf
    for lc in grid:
        _, cov = KMP(kernel=kernel, lam_cov=float(lc), **params).fit(t, mu, sigma).predict(t, return_cov=True)
        ratio = np.trace(cov, axis1=1, axis2=2) / tr_ref
        if np.any(ratio <= 0):
            continue
        err = abs(float(np.median(np.log(ratio))))
        if err < best_err:
            best, best_err = float(lc), err
    return best


def _score(actual: np.ndarray, pred: np.ndarray) -> tuple[float, float]:
    return float(pearson_r(actual, pred)), float(rmse(actual, pred))


@single_threaded
def evaluate_kernels(model: SynergyModel, kernels: Sequence[str] = KERNEL_NAMES, *, select: str = "cv",
                     given: dict[str, float] | None = None, grid: dict[str, Sequence[float]] | None = None,
                     n_components: int | None = None, via_var: float = 1e-4, objects: Sequence[str] | None = None,
                     lam_cov: float | None = None, seed: int = 0, stride: int = 2,
                     progress: Callable[[str], None] | None = None) -> KernelEvaluation:
    """Leave-one-object-out evaluation of KMP per kernel (see the module docstring).

    Parameters
    ----------
    model : SynergyModel
    kernels : kernel names (Eqs. C, D, E)
    select : {"cv", "given"}
        Inner leave-one-object-out CV over ``grid``, or the ``given`` hyper-parameters.
    given : dict with ``length_scale``, ``lam`` (and ``alpha``) for ``select="given"``.
    n_components : GMM components of the training references (default: the model's shared reference count).
    via_var : variance of the adaptation via-/end-points (units of e squared).
    lam_cov : covariance regulariser of the predicted band (default: `calibrate_lam_cov` per fold).
    objects : held-out objects (default: every object class of the model).
    stride : the training-reference GMMs use every stride-th sample of each demonstration (speed).

    Returns
    -------
    KernelEvaluation

    Runs single-threaded (`ks_cli.learning._threads`): every system here is small.
    """
    kernels = [str(k).strip().lower() for k in kernels]
    for k in kernels:
        if k not in KERNEL_NAMES:
            raise LearningInputError(f"unknown kernel {k!r}; expected one of {', '.join(KERNEL_NAMES)}")
    if select not in ("cv", "given"):
        raise LearningInputError(f"select must be 'cv' or 'given', got {select!r}")
    via_var = positive(via_var, "via-point variance")
    all_objs = [o for o in model.objects if o in model.trajectories.objects]
    objs = list(objects) if objects is not None else all_objs
    for o in objs:
        if o not in all_objs:
            raise LearningInputError(f"the model has no object '{o}'; it has {', '.join(all_objs)}")
    if len(all_objs) < (3 if select == "cv" else 2):
        raise LearningInputError(
            f"leave-one-object-out needs at least {3 if select == 'cv' else 2} object classes with 2 or more "
            f"demonstrations, the model has {len(all_objs)}")
    if select == "given":
        if not given:
            raise LearningInputError("select='given' needs hyper-parameters (length_scale, lam, alpha)")
        for key, v in given.items():
            positive(v, key)
    K = int(n_components or model.shared.n_components)
    tr = model.trajectories
    k = tr.n_synergies
    n_points = model.shared.n_points
    cache: dict[frozenset, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def training_ref(excluded: frozenset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if excluded not in cache:
            idx = tr.indices([o for o in all_objs if o not in excluded])
            ref = fit_reference(tr, idx, "train", with_velocity=False, n_components=K, n_points=n_points,
                                seed=seed, stride=stride, tol=1e-3)
            cache[excluded] = (ref.t, ref.mu, ref.sigma)
        return cache[excluded]

    own = {o: (model.references[o].t, model.references[o].mu[:, :k], model.references[o].sigma[:, :k, :k])
           for o in all_objs}
    adapt = {o: adaptation_points(model, o, via_var) for o in all_objs}

    def heldout(kernel: str, params: dict[str, float], excluded: frozenset, target: str, cov: bool = False,
                lam_cov: float | None = None):
        t, mu, sigma = training_ref(excluded)
        kmp = KMP(kernel=kernel, lam_cov=lam_cov, **params).fit(t, mu, sigma)
        a = adapt[target]
        kmp.add_via_points(a.t, a.mu, a.sigma)
        tt = own[target][0]
        return kmp.predict(tt, return_cov=cov)

    results: dict[str, KernelResult] = {}
    for kernel in kernels:
        grid_k = param_grid(kernel, grid) if select == "cv" else []
        cv_scores = np.full((len(objs), len(grid_k)), np.nan) if select == "cv" else None
        chosen: list[dict[str, float]] = []
        rh, eh, rt, et = (np.empty(len(objs)) for _ in range(4))
        actual, pred, pvar, fits = (np.empty((len(objs), n_points, k)) for _ in range(4))
        for f, o in enumerate(objs):
            if progress:
                progress(f"{kernel}: held-out {o}")
            if select == "cv":
                inner = [x for x in all_objs if x != o]
                for g, params in enumerate(grid_k):
                    errs = [rmse(own[x][1], heldout(kernel, params, frozenset({o, x}), x)) for x in inner]
                    cv_scores[f, g] = float(np.mean(errs))
                params = dict(grid_k[int(np.nanargmin(cv_scores[f]))])
            else:
                params = {key: float(v) for key, v in given.items()
                          if key in ("length_scale", "lam") or (key == "alpha" and kernel == "cauchy")}
            lc = lam_cov if lam_cov is not None else calibrate_lam_cov(kernel, params, *training_ref(frozenset({o})))
            chosen.append({**params, "lam_cov": lc})
            mean, cov = heldout(kernel, params, frozenset({o}), o, cov=True, lam_cov=lc)
            actual[f] = own[o][1]
            pred[f] = mean
            pvar[f] = np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None)
            rh[f], eh[f] = _score(actual[f], mean)
            t_o, mu_o, s_o = own[o]
            fits[f] = KMP(kernel=kernel, **chosen[f]).fit(t_o, mu_o, s_o).predict(t_o)
            rt[f], et[f] = _score(mu_o, fits[f])
        acts = actual.reshape(-1, k)
        pooled = {"heldout_R": float(pearson_r(acts, pred.reshape(-1, k))),
                  "heldout_rmse": float(rmse(acts, pred.reshape(-1, k))),
                  "train_R": float(pearson_r(acts, fits.reshape(-1, k))),
                  "train_rmse": float(rmse(acts, fits.reshape(-1, k)))}
        results[kernel] = KernelResult(
            kernel=kernel, objects=list(objs), params=chosen, r_heldout=rh, rmse_heldout=eh, r_train=rt,
            rmse_train=et, pooled=pooled, t=own[objs[0]][0], actual=actual, predicted=pred, predicted_var=pvar,
            grid=grid_k, cv_scores=cv_scores)
    return KernelEvaluation(results=results, select=select, n_components=K, via_var=via_var, objects=list(objs),
                            config={"kernels": kernels, "select": select, "given": given, "grid": grid,
                                    "n_components": K, "via_var": via_var, "lam_cov": lam_cov, "seed": seed})


__all__ = ["evaluate_kernels", "KernelEvaluation", "KernelResult", "param_grid", "adaptation_points",
           "DEFAULT_GRID"]
