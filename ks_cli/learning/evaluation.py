"""Kernel evaluation of Table II / Fig. 4: KMP reproduction and generalisation per kernel, leak-free.

Protocol (leave-one-object-out; ``NOTES.md``: score against demonstrations the KMP did not see).
For every object class ``o`` with a complete descriptor (the held-out object):

1. the *training reference* is the GMR of the demonstrations of every other object (a GMM over
   ``[tau, e]`` with the model's component count);
2. a KMP with the kernel under test is fitted on it and *adapted* to ``o`` only through what the
   system knows at run time: ``o``'s descriptor (shape and size) given to an *adapter*
   (`ks_cli.learning.adaptation`: the paper's Eq. 7 mapping, or its data-driven stand-in for hands
   without kinematics) together with the `TrainingPrior` of the fold (the training reference, the
   training objects' mean grasp-end time, their descriptors and grasp coefficients). Nothing
   computed from ``o``'s demonstrations reaches the prediction;
3. the adapted prediction is scored *per synergy* with R (Pearson, Eq. A) and rMSE (Eq. B) against
   ``o``'s own GMR reference; the table gives the mean over held-out objects and the standard
   deviation across them. Pooled figures (all points and synergies flattened, dominated by the
   offsets between synergies) are kept, labelled as pooled;
4. the same folds score two baselines: *no adaptation* (the training reference as it is) and
   *nearest training object* (the GMR reference of the training object most similar by descriptor,
   `ks_cli.learning.adaptation.nearest_object`);
5. the *training* figures score a KMP fitted on ``o``'s own reference against that reference.

The synergy subspace (E, theta_0) is the model's, fitted on every demonstration including the
held-out object's: it is the hand's subspace, not an object-specific quantity. Hyper-parameters
(``length_scale``, ``lam``; ``alpha`` for Cauchy) are given or chosen per fold by an inner
leave-one-object-out over the training objects only (``select="cv"``, lowest mean rMSE; the
inner folds are adapted the same leak-free way). The covariance regulariser ``lam_cov`` only
scales the predicted band: it is calibrated on the training reference (`calibrate_lam_cov`)
unless given. Positions only (``e``, no velocity) so that the three kernels are compared on the
same task. The whole cross-validation runs in `evaluate_kernels`; its independent unit is one
held-out object (`evaluate_heldout_object`: every kernel with its inner CV grid, and the baselines'
fold), a pure function of the object and the shared `FoldSetup`, so the units can run in any
order, in other processes or on a Dask cluster (``map_units``) with bit-identical results.

The unit lives in `ks_cli.learning.heldout`, the result types and scores (Eqs. A, B) in
`ks_cli.learning.kernel_scores`; both are re-exported here.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ks_cli.learning._threads import single_threaded
from ks_cli.learning._validation import LearningInputError, positive
from ks_cli.learning.adaptation import Adapter, regression_adapter
from ks_cli.learning.heldout import (
    DEFAULT_GRID,
    LAM_COV_GRID,
    FoldSetup,
    HeldoutFold,
    KernelFold,
    calibrate_lam_cov,
    descriptor_of,
    evaluate_heldout_object,
    own_reference,
    param_grid,
)
from ks_cli.learning.kernel_scores import (
    BaselineResult,
    KernelEvaluation,
    KernelResult,
    Scores,
    adaptation_gain,
    per_synergy_scores,
    pooled_scores,
)
from ks_cli.learning.kernels import KERNEL_NAMES
from ks_cli.learning.model import SynergyModel

BASELINES: tuple[str, ...] = ("no_adaptation", "nearest_object")


def _in_order(fn: Callable[[Any], Any], items: list[Any]) -> list[Any]:
    return [fn(x) for x in items]


@single_threaded
def evaluate_kernels(model: SynergyModel, kernels: Sequence[str] = KERNEL_NAMES, *, select: str = "cv",
                     given: dict[str, float] | None = None, grid: dict[str, Sequence[float]] | None = None,
                     n_components: int | None = None, via_var: float = 1e-4, objects: Sequence[str] | None = None,
                     lam_cov: float | None = None, seed: int = 0, stride: int = 2,
                     adapter: Adapter | None = None, adaptation: str = "regression",
                     map_units: Callable[[Callable[[Any], Any], list[Any]], list[Any]] | None = None
                     ) -> KernelEvaluation:
    """Leave-one-object-out evaluation of KMP per kernel with baselines (see the module docstring).

    Parameters
    ----------
    model : SynergyModel
    kernels : kernel names (Eqs. C, D, E)
    select : {"cv", "given"}
        Inner leave-one-object-out CV over ``grid``, or the ``given`` hyper-parameters.
    given : dict with ``length_scale``, ``lam`` (and ``alpha``) for ``select="given"``.
    n_components : GMM components of the training references (default: the model's shared reference count).
    via_var : variance of the adaptation via-points (units of e squared).
    lam_cov : covariance regulariser of the predicted band (default: `calibrate_lam_cov` per fold).
    objects : held-out objects (default: every object class of the model).
    stride : the training-reference GMMs use every stride-th sample of each demonstration (speed).
    adapter : descriptor + training prior -> via-points (default: `regression_adapter`); the
        command passes the Eq. 7 adapter (`ks_cli.control.adaptation.eq7_adapter`) when the hand
        has a kinematic model.
    adaptation : the adapter's name, recorded.
    map_units : ``map_units(fn, items) -> [fn(item) for item in items]`` in item order; how the
        units (one held-out object each, `evaluate_heldout_object`) are run. Default: a plain loop
        in this process; the command passes a `ks_cli.parallel.UnitPool` (processes, a Dask
        cluster, a progress bar). The result does not depend on it.

    Returns
    -------
    KernelEvaluation
        Objects whose descriptor is incomplete (no size or shape) are left out of the held-out
        objects and listed in ``skipped``; they still serve as training data.

    Runs single-threaded (`ks_cli.learning._threads`): every system here is small.
    """
    kernels = [str(k).strip().lower() for k in kernels]
    for k in kernels:
        if k not in KERNEL_NAMES:
            raise LearningInputError(f"unknown kernel {k!r}; expected one of {', '.join(KERNEL_NAMES)}")
    if select not in ("cv", "given"):
        raise LearningInputError(f"select must be 'cv' or 'given', got {select!r}")
    via_var = positive(via_var, "via-point variance")
    adapter = adapter or regression_adapter(via_var)
    all_objs = [o for o in model.objects if o in model.trajectories.objects]
    requested = list(objects) if objects is not None else all_objs
    for o in requested:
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
    grids = {kernel: param_grid(kernel, grid) for kernel in kernels} if select == "cv" else {}
    desc = {o: descriptor_of(model, o) for o in all_objs}
    skipped = {o: "no object size or shape in its demonstrations" for o in requested if not desc[o].complete}
    objs = [o for o in requested if o not in skipped]
    if not objs:
        raise LearningInputError(f"no held-out object has a descriptor (size and shape): {', '.join(skipped)}")
    K = int(n_components or model.shared.n_components)
    k = model.trajectories.n_synergies
    setup = FoldSetup(model=model, kernels=tuple(kernels), select=select, given=given, grid=grid, n_components=K,
                      lam_cov=lam_cov, seed=seed, stride=stride, adapter=adapter, objects=tuple(all_objs),
                      descriptors=desc)
    folds: list[HeldoutFold] = (map_units or _in_order)(functools.partial(evaluate_heldout_object, setup=setup),
                                                         list(objs))
    own = {o: own_reference(model, o, k) for o in objs}
    actual = np.stack([own[o][1] for o in objs])
    F = len(objs)

    baselines: dict[str, BaselineResult] = {}
    for name in BASELINES:
        pred_b = np.stack([fold.baselines[name] for fold in folds])
        sc = [per_synergy_scores(actual[f], pred_b[f]) for f in range(F)]
        baselines[name] = BaselineResult(name=name, objects=list(objs), predicted=pred_b,
                                         sources=[fold.sources[name] for fold in folds],
                                         scores=Scores(r=np.array([s[0] for s in sc]), rmse=np.array([s[1] for s in sc])))
    results: dict[str, KernelResult] = {}
    for kernel in kernels:
        kf = [fold.kernels[kernel] for fold in folds]
        pred = np.stack([x.predicted for x in kf])
        fits = np.stack([x.fit for x in kf])
        held = [per_synergy_scores(actual[f], pred[f]) for f in range(F)]
        train = [per_synergy_scores(own[o][1], fits[f]) for f, o in enumerate(objs)]
        hr, he = pooled_scores(actual, pred)
        trr, tre = pooled_scores(actual, fits)
        results[kernel] = KernelResult(
            kernel=kernel, objects=list(objs), params=[x.params for x in kf],
            heldout=Scores(np.array([s[0] for s in held]), np.array([s[1] for s in held])),
            train=Scores(np.array([s[0] for s in train]), np.array([s[1] for s in train])),
            pooled={"heldout_R": hr, "heldout_rmse": he, "train_R": trr, "train_rmse": tre},
            t=own[objs[0]][0], actual=actual, predicted=pred, predicted_var=np.stack([x.predicted_var for x in kf]),
            via_t=[x.via_t for x in kf], via_e=[x.via_e for x in kf], grid=grids.get(kernel, []),
            cv_scores=np.stack([x.cv_scores for x in kf]) if select == "cv" else None)
    return KernelEvaluation(results=results, select=select, n_components=K, via_var=via_var, objects=list(objs),
                            baselines=baselines, adaptation=adaptation, skipped=skipped,
                            config={"kernels": kernels, "select": select, "given": given, "grid": grid,
                                    "n_components": K, "via_var": via_var, "lam_cov": lam_cov, "seed": seed,
                                    "adaptation": adaptation})


__all__ = ["evaluate_kernels", "evaluate_heldout_object", "FoldSetup", "HeldoutFold", "KernelFold", "KernelEvaluation",
           "KernelResult", "BaselineResult", "Scores", "param_grid", "descriptor_of", "per_synergy_scores",
           "adaptation_gain", "calibrate_lam_cov", "DEFAULT_GRID", "LAM_COV_GRID", "BASELINES"]
