"""One held-out object of the kernel evaluation: the unit of `ks_cli.learning.evaluation`.

`evaluate_heldout_object` holds one object class out, fits the training reference (GMR of every
other object), adapts KMP (Eq. 2) to the object through its descriptor only (`FoldSetup.adapter`,
`ks_cli.learning.adaptation`), chooses each kernel's hyper-parameters by an inner
leave-one-object-out over the training objects (`param_grid`) and calibrates the covariance
regulariser on training data (`calibrate_lam_cov`). It is a pure function of the object and the
shared `FoldSetup`, so units can run in any order or process with bit-identical results.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ks_cli.learning._threads import single_threaded
from ks_cli.learning._validation import LearningInputError, positive
from ks_cli.learning.adaptation import Adaptation, Adapter, ObjectDescriptor, TrainingPrior, nearest_object
from ks_cli.learning.kmp import KMP
from ks_cli.learning.metrics import rmse
from ks_cli.learning.model import SynergyModel, fit_reference
from ks_cli.learning.trajectories import PHASES

DEFAULT_GRID: dict[str, tuple[float, ...]] = {
    "length_scale": (0.1, 0.3, 1.0),
    "lam": (0.01, 0.1, 1.0),
    "alpha": (0.5, 2.0),
}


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


def descriptor_of(model: SynergyModel, obj: str) -> ObjectDescriptor:
    """The object's descriptor as perception would report it: class, shape and extents."""
    ref = model.references[obj]
    return ObjectDescriptor(name=obj, shape=str(ref.object_shape or ""),
                            size=np.asarray(ref.object_size, dtype=float).reshape(-1))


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


@dataclass(frozen=True)
class FoldSetup:
    """What every held-out-object unit shares: the model, the protocol's settings and the adapter.

    Plain data and the adapter (a closure over arrays), so that a unit can be sent to another
    process or a Dask worker (``cloudpickle``)."""

    model: SynergyModel
    kernels: tuple[str, ...]
    select: str
    given: dict[str, float] | None
    grid: dict[str, Sequence[float]] | None
    n_components: int
    lam_cov: float | None
    seed: int
    stride: int
    adapter: Adapter
    objects: tuple[str, ...]                  # every object class (training data of the folds)
    descriptors: dict[str, ObjectDescriptor]


@dataclass
class KernelFold:
    """One kernel on one held-out object."""

    params: dict[str, float]                  # chosen hyper-parameters and lam_cov
    cv_scores: np.ndarray                     # (G,) inner mean rMSE per grid point (empty for select="given")
    predicted: np.ndarray                     # (N, k) adapted KMP mean
    predicted_var: np.ndarray                 # (N, k) its variance
    via_t: np.ndarray                         # (V,)
    via_e: np.ndarray                         # (V, k)
    fit: np.ndarray                           # (N, k) KMP fitted on the object's own reference (training figures)


@dataclass
class HeldoutFold:
    """The unit of `evaluate_kernels`: every kernel (with its inner CV) and the baselines on one held-out object."""

    obj: str
    kernels: dict[str, KernelFold]
    baselines: dict[str, np.ndarray]          # name -> (N, k) prediction
    sources: dict[str, str]                   # name -> what the prediction is


def own_reference(model: SynergyModel, obj: str, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The object's own GMR reference (t, mu, sigma) on the first k synergies."""
    ref = model.references[obj]
    return ref.t, ref.mu[:, :k], ref.sigma[:, :k, :k]


@single_threaded
def evaluate_heldout_object(obj: str, setup: FoldSetup) -> HeldoutFold:
    """Hold ``obj`` out: the baselines and, per kernel, the inner CV grid, the adapted prediction and the training fit.

    A pure function of its arguments (every GMM is seeded by ``setup.seed``), so the result does not
    depend on where or in which order the units run. The training references of the fold and of
    its inner folds are cached within the unit and shared by the kernels.
    """
    model, all_objs, desc = setup.model, list(setup.objects), setup.descriptors
    tr = model.trajectories
    k = tr.n_synergies
    gi = PHASES.index("grasp")
    cache: dict[frozenset, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    priors: dict[frozenset, TrainingPrior] = {}
    adapted: dict[tuple[frozenset, str], Adaptation] = {}
    own = {o: own_reference(model, o, k) for o in all_objs}

    def training_ref(excluded: frozenset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if excluded not in cache:
            idx = tr.indices([o for o in all_objs if o not in excluded])
            ref = fit_reference(tr, idx, "train", with_velocity=False, n_components=setup.n_components,
                                n_points=model.shared.n_points, seed=setup.seed, stride=setup.stride, tol=1e-3)
            cache[excluded] = (ref.t, ref.mu, ref.sigma)
        return cache[excluded]

    def prior(excluded: frozenset) -> TrainingPrior:
        if excluded not in priors:
            train = [o for o in all_objs if o not in excluded]
            tg = tr.phase_bounds[tr.indices(train), gi, 1]
            tg = tg[np.isfinite(tg)]
            if tg.size == 0:
                raise LearningInputError("the training demonstrations have no grasp phase: the grasp time of the "
                                         "adaptation is unknown")
            t, mu, _ = training_ref(excluded)
            priors[excluded] = TrainingPrior(
                t=t, mu=mu, t_grasp=float(np.mean(tg)), descriptors=[desc[o] for o in train],
                e_grasp=np.array([np.asarray(model.references[o].e_g, float)[:k] for o in train]))
        return priors[excluded]

    def adaptation_for(excluded: frozenset, target: str) -> Adaptation:
        key = (excluded, target)
        if key not in adapted:
            adapted[key] = setup.adapter(desc[target], prior(excluded))
        return adapted[key]

    def heldout(kernel: str, params: dict[str, float], excluded: frozenset, target: str, cov: bool = False,
                lam_cov: float | None = None):
        t, mu, sigma = training_ref(excluded)
        kmp = KMP(kernel=kernel, lam_cov=lam_cov, **params).fit(t, mu, sigma)
        a = adaptation_for(excluded, target)
        kmp.add_via_points(a.t, a.mu, a.sigma)
        return kmp.predict(own[target][0], return_cov=cov)

    fold = frozenset({obj})
    t_o, mu_o, s_o = own[obj]
    baselines, sources = {}, {}
    t, mu, _ = training_ref(fold)
    baselines["no_adaptation"] = np.column_stack([np.interp(t_o, t, mu[:, j]) for j in range(k)])
    sources["no_adaptation"] = "training reference"
    near = nearest_object(desc[obj], [desc[x] for x in all_objs if x != obj])
    baselines["nearest_object"] = np.column_stack([np.interp(t_o, own[near][0], own[near][1][:, j])
                                                   for j in range(k)])
    sources["nearest_object"] = near

    kfolds: dict[str, KernelFold] = {}
    for kernel in setup.kernels:
        if setup.select == "cv":
            grid_k = param_grid(kernel, setup.grid)
            cv = np.full(len(grid_k), np.nan)
            inner = [x for x in all_objs if x != obj and desc[x].complete]
            for g, params in enumerate(grid_k):
                cv[g] = float(np.mean([rmse(own[x][1], heldout(kernel, params, frozenset({obj, x}), x))
                                       for x in inner]))
            params = dict(grid_k[int(np.nanargmin(cv))])
        else:
            cv = np.empty(0)
            params = {key: float(v) for key, v in (setup.given or {}).items()
                      if key in ("length_scale", "lam") or (key == "alpha" and kernel == "cauchy")}
        lc = setup.lam_cov if setup.lam_cov is not None else calibrate_lam_cov(kernel, params, *training_ref(fold))
        chosen = {**params, "lam_cov": lc}
        mean, cov = heldout(kernel, params, fold, obj, cov=True, lam_cov=lc)
        a = adaptation_for(fold, obj)
        kfolds[kernel] = KernelFold(
            params=chosen, cv_scores=cv, predicted=mean,
            predicted_var=np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None),
            via_t=np.asarray(a.t, float), via_e=np.asarray(a.mu, float),
            fit=KMP(kernel=kernel, **chosen).fit(t_o, mu_o, s_o).predict(t_o))
    return HeldoutFold(obj=obj, kernels=kfolds, baselines=baselines, sources=sources)


__all__ = ["DEFAULT_GRID", "LAM_COV_GRID", "FoldSetup", "HeldoutFold", "KernelFold", "calibrate_lam_cov", "descriptor_of",
           "evaluate_heldout_object", "own_reference", "param_grid"]
