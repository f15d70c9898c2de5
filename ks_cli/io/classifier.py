"""The ``classifier`` artifact: an RBF-SVM stored as its parameters (no pickle), rebuilt exactly.

Layout::

    model/            scaler_mean, scaler_scale, scaler_var (n_features,); support (n_SV,) int32;
                      support_vectors (n_SV, n_features); n_support (n_classes,) int32;
                      dual_coef (n_classes-1, n_SV); intercept, prob_a, prob_b (n_pairs,);
                      @attrs: C, gamma, gamma_param, n_train, random_state, scaler_n_samples_seen,
                      feature_set, cv_accuracy
    classes           (n_classes,) str
    feature_names     (n_features,) str
    training/         X (n_samples, n_features), y (n_samples,) str, cv_confusion
                      (n_classes, n_classes + 1) int (last column: predicted outside the classes)
    root config       {"perception": PerceptionParams used to extract the training features, "cv": ...}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.artifacts import read_artifact, write_artifact
from ks_cli.errors import KsError
from ks_cli.perception.classifier import ClusterClassifier
from ks_cli.perception.features import FEATURE_NAMES, FEATURE_SET

_ARRAYS = ("scaler_mean", "scaler_scale", "scaler_var", "support", "support_vectors", "n_support", "dual_coef",
           "intercept", "prob_a", "prob_b")
_SCALARS = ("C", "gamma", "gamma_param", "n_train", "random_state", "scaler_n_samples_seen", "feature_set",
            "cv_accuracy")


def classifier_tree(clf: ClusterClassifier, X: np.ndarray | None = None, y=None) -> dict[str, Any]:
    p = clf.to_params()
    model: dict[str, Any] = {k: p[k] for k in _ARRAYS}
    model["@attrs"] = {k: p[k] for k in _SCALARS}
    tree: dict[str, Any] = {"model": model, "classes": list(p["classes"]), "feature_names": list(p["feature_names"])}
    training: dict[str, Any] = {"cv_confusion": p["cv_confusion"]}
    if X is not None and y is not None:
        training["X"] = np.asarray(X, dtype=np.float64)
        training["y"] = [str(v) for v in y]
    tree["training"] = training
    return tree


def save_classifier(path: str | Path, clf: ClusterClassifier, *, X=None, y=None, config=None, inputs=(),
                    seed=None, force: bool = False) -> Path:
    """Write a fitted classifier as a ``classifier`` artifact."""
    return write_artifact(path, "classifier", classifier_tree(clf, X, y), config=config, inputs=inputs, seed=seed,
                          force=force)


def load_classifier(path: str | Path) -> ClusterClassifier:
    """Rebuild a classifier from its artifact (predictions identical to the saved model).

    The returned object carries ``training_config_`` (the artifact's config: the perception
    parameters used for its training features). Raises `KsError` naming the file when the
    artifact is not a classifier or was trained on another feature set.
    """
    art = read_artifact(path, "classifier")
    try:
        model = art["model"]
        params: dict[str, Any] = {k: model[k] for k in _ARRAYS}
        params.update({k: model["@attrs"][k] for k in _SCALARS})
        params["classes"] = _strs(art["classes"])
        params["feature_names"] = _strs(art["feature_names"])
        params["cv_confusion"] = art.tree.get("training", {}).get("cv_confusion", np.zeros((0, 0)))
    except KeyError as exc:
        raise KsError(f"classifier artifact lacks '{exc.args[0]}' (damaged or written by another tool)", art.path) from None
    if params["feature_set"] != FEATURE_SET or tuple(params["feature_names"]) != FEATURE_NAMES:
        raise KsError(f"classifier uses feature set '{params['feature_set']}' with {len(params['feature_names'])} "
                      f"features; this ks computes '{FEATURE_SET}' with {len(FEATURE_NAMES)}: retrain with ks train-svm",
                      art.path)
    if np.asarray(params["support_vectors"]).shape[1:] != (len(FEATURE_NAMES),):
        raise KsError("classifier support vectors do not match its feature names", art.path)
    clf = ClusterClassifier.from_params(params)
    clf.training_config_ = dict(art.config)
    training = art.tree.get("training", {})
    clf.training_X_ = training.get("X")
    clf.training_y_ = _strs(training["y"]) if "y" in training else None
    return clf


def _strs(v: Any) -> list[str]:
    if isinstance(v, str):
        return [v]
    return [str(x) for x in (v if v is not None else [])]
