"""`KernelEvaluation` <-> ``kernel_evaluation`` artifact (``kernels.h5``); layout in ``docs/learning.md``.

```
/                   root attrs: config, inputs, seed, kernels, select, objects, n_components, via_var
table/              kernels (3,) str; R_heldout, rmse_heldout, R_train, rmse_train (3,)   (Table II)
kernels/<kernel>/   objects (F,) str; R_heldout, rmse_heldout, R_train, rmse_train (F,) per fold;
                    length_scale, lam, alpha, lam_cov (F,) chosen per fold; t (N,); actual, predicted,
                    predicted_var (F, N, k); cv_grid (G, 3) [length_scale, lam, alpha];
                    cv_rmse (F, G) inner mean rMSE (select=cv)
```
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.artifacts import Dataset, read_artifact, write_artifact
from ks_cli.errors import KsError
from ks_cli.learning.evaluation import KernelEvaluation, KernelResult

KIND = "kernel_evaluation"
_ROWS = ("R_heldout", "rmse_heldout", "R_train", "rmse_train")
_POOLED = {"R_heldout": "heldout_R", "rmse_heldout": "heldout_rmse", "R_train": "train_R", "rmse_train": "train_rmse"}


def kernel_evaluation_tree(ev: KernelEvaluation) -> dict[str, Any]:
    kernels = list(ev.results)
    table: dict[str, Any] = {"kernels": kernels}
    for row in _ROWS:
        table[row] = np.array([ev.results[k].pooled[_POOLED[row]] for k in kernels])
    groups = {}
    for k, r in ev.results.items():
        g: dict[str, Any] = {
            "objects": r.objects,
            "R_heldout": r.r_heldout, "rmse_heldout": r.rmse_heldout, "R_train": r.r_train, "rmse_train": r.rmse_train,
            "length_scale": np.array([p["length_scale"] for p in r.params]),
            "lam": np.array([p["lam"] for p in r.params]),
            "alpha": np.array([p.get("alpha", np.nan) for p in r.params]),
            "lam_cov": np.array([p.get("lam_cov", np.nan) for p in r.params]),
            "t": Dataset(r.t, units="1"), "actual": r.actual, "predicted": r.predicted,
            "predicted_var": r.predicted_var,
        }
        if r.cv_scores is not None and r.grid:
            g["cv_grid"] = np.array([[p["length_scale"], p["lam"], p.get("alpha", np.nan)] for p in r.grid])
            g["cv_rmse"] = r.cv_scores
        groups[k] = g
    return {"@attrs": {"kernels": kernels, "select": ev.select, "objects": ev.objects,
                       "n_components": int(ev.n_components), "via_var": float(ev.via_var)},
            "table": table, "kernels": groups}


def save_kernel_evaluation(path: str | Path, ev: KernelEvaluation, *, inputs: Iterable[Any] = (),
                           seed: Any = None, force: bool = False) -> Path:
    return write_artifact(path, KIND, kernel_evaluation_tree(ev), config=ev.config, inputs=inputs, seed=seed,
                          force=force)


def load_kernel_evaluation(path: str | Path) -> KernelEvaluation:
    """Read a ``kernel_evaluation`` artifact back into a `KernelEvaluation`."""
    p = Path(path)
    art = read_artifact(p, KIND)
    try:
        results = {}
        order = art.tree["table"]["kernels"]
        order = [order] if isinstance(order, str) else list(order)
        for k in order:
            g = art.tree["kernels"][k]
            objs = [g["objects"]] if isinstance(g["objects"], str) else list(g["objects"])
            F = len(objs)
            alpha = np.atleast_1d(g["alpha"])
            params = []
            for f in range(F):
                d = {"length_scale": float(np.atleast_1d(g["length_scale"])[f]), "lam": float(np.atleast_1d(g["lam"])[f])}
                if np.isfinite(alpha[f]):
                    d["alpha"] = float(alpha[f])
                if "lam_cov" in g and np.isfinite(np.atleast_1d(g["lam_cov"])[f]):
                    d["lam_cov"] = float(np.atleast_1d(g["lam_cov"])[f])
                params.append(d)
            actual = np.asarray(g["actual"], float)
            pooled = {}
            pred = np.asarray(g["predicted"], float)
            i = list(art.tree["table"]["kernels"]).index(k) if not isinstance(art.tree["table"]["kernels"], str) else 0
            for row in _ROWS:
                pooled[_POOLED[row]] = float(np.atleast_1d(art.tree["table"][row])[i])
            grid = []
            if "cv_grid" in g:
                for row in np.atleast_2d(g["cv_grid"]):
                    d = {"length_scale": float(row[0]), "lam": float(row[1])}
                    if np.isfinite(row[2]):
                        d["alpha"] = float(row[2])
                    grid.append(d)
            results[k] = KernelResult(
                kernel=k, objects=objs, params=params, r_heldout=np.atleast_1d(g["R_heldout"]),
                rmse_heldout=np.atleast_1d(g["rmse_heldout"]), r_train=np.atleast_1d(g["R_train"]),
                rmse_train=np.atleast_1d(g["rmse_train"]), pooled=pooled, t=np.asarray(g["t"], float),
                actual=actual, predicted=pred, predicted_var=np.asarray(g["predicted_var"], float), grid=grid,
                cv_scores=np.asarray(g["cv_rmse"], float) if "cv_rmse" in g else None)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise KsError(f"damaged kernel evaluation ({type(exc).__name__}: {exc})", p) from None
    a = art.attrs
    return KernelEvaluation(results=results, select=str(a.get("select", "")), n_components=int(a.get("n_components", 0)),
                            via_var=float(a.get("via_var", float("nan"))),
                            objects=[a["objects"]] if isinstance(a.get("objects"), str) else list(a.get("objects", [])),
                            config=dict(art.config))


__all__ = ["KIND", "save_kernel_evaluation", "load_kernel_evaluation", "kernel_evaluation_tree"]
