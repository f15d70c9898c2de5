"""RBF-SVM object classifier over cluster features (paper Section II-B).

`ClusterClassifier` standardises the features (``StandardScaler``) and fits a scikit-learn
``SVC(kernel="rbf", probability=True)`` whose ``C`` and ``gamma`` are chosen by stratified
k-fold cross-validation (``GridSearchCV``). It is stored as *parameters* (`to_params`: scaler
mean/scale, support vectors, dual coefficients, intercepts, Platt coefficients, class labels,
kernel parameters, feature names) and rebuilt by `from_params`, which sets the fitted
attributes of a fresh ``SVC`` so that libsvm computes exactly the same decision values and
probabilities as before (no pickle).

Labels come from the arg-max of the class probabilities; a cluster whose best probability is
below ``min_confidence`` is labelled `UNKNOWN`.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

UNKNOWN = "unknown"
UNLABELLED = "unlabelled"


class ClusterClassifier:
    """Standardised RBF-SVM with C and gamma picked by stratified cross-validation.

    Parameters
    ----------
    C_grid : candidate C values.
    gamma_grid : candidate RBF gamma values (1/feature^2 after standardisation); ``"scale"`` allowed.
    cv : folds of the stratified cross-validation (reduced to the smallest class size if needed).
    random_state : seed of the fold shuffling and of libsvm's Platt scaling.
    feature_names : names of the feature columns (stored with the model).
    feature_set : name of the feature set (a model is only applied to the same set).

    Attributes (after `fit`)
    ------------------------
    classes_ : (n_classes,) labels; best_params_ : dict; cv_accuracy_ : float;
    cv_confusion_ : (n_classes, n_classes) counts (rows true, columns predicted) of the
    cross-validated predictions of the chosen model; scaler_, svc_ : the fitted estimators.
    """

    def __init__(self, C_grid=(0.3, 1.0, 3.0, 10.0, 30.0, 100.0), gamma_grid=(0.003, 0.01, 0.03, 0.1, "scale"),
                 cv: int = 5, random_state: int = 0, feature_names: tuple[str, ...] = (),
                 feature_set: str = "") -> None:
        self.C_grid = C_grid
        self.gamma_grid = gamma_grid
        self.cv = cv
        self.random_state = random_state
        self.feature_names = feature_names
        self.feature_set = feature_set

    def fit(self, X: np.ndarray, y) -> ClusterClassifier:
        """Fit on features X (n_samples, n_features) and labels y (n_samples,)."""
        from sklearn.model_selection import GridSearchCV, StratifiedKFold, cross_val_predict
        from sklearn.preprocessing import StandardScaler
        from sklearn.svm import SVC

        X = np.asarray(X, dtype=np.float64)
        y = np.asarray([str(v) for v in y])
        if X.ndim != 2 or len(X) != len(y):
            raise ValueError(f"Expected X of shape (n_samples, n_features) matching y, got {X.shape} and {y.shape}")
        classes, counts = np.unique(y, return_counts=True)
        if classes.size < 2:
            raise ValueError(f"Expected at least 2 classes, got {classes.tolist()}")
        n_splits = int(min(self.cv, counts.min()))
        if n_splits < 2:
            raise ValueError(f"Expected at least 2 samples per class for cross-validation, got "
                             f"{dict(zip(classes.tolist(), counts.tolist()))}; add samples of the rare classes")
        self.scaler_ = StandardScaler().fit(X)
        Xs = self.scaler_.transform(X)
        folds = StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=self.random_state)
        grid = GridSearchCV(SVC(kernel="rbf"), {"C": list(self.C_grid), "gamma": list(self.gamma_grid)},
                            cv=folds, scoring="accuracy", n_jobs=1)
        grid.fit(Xs, y)
        self.best_params_ = dict(grid.best_params_)
        self.cv_accuracy_ = float(grid.best_score_)
        pred = cross_val_predict(SVC(kernel="rbf", **self.best_params_), Xs, y, cv=folds)
        self.classes_ = classes
        self.cv_confusion_ = confusion_matrix(y, pred, classes)
        with warnings.catch_warnings():
            # scikit-learn 1.9 deprecates probability=True (Platt scaling inside libsvm); it is what
            # the stored parameters (probA_/probB_) describe, so keep it while it exists
            warnings.simplefilter("ignore", FutureWarning)
            self.svc_ = SVC(kernel="rbf", probability=True, random_state=self.random_state,
                            **self.best_params_).fit(Xs, y)
        self.n_features_in_ = X.shape[1]
        return self

    def _check(self, X) -> np.ndarray:
        if not hasattr(self, "svc_"):
            raise RuntimeError("This ClusterClassifier is not fitted yet; call fit or from_params first")
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if X.shape[1] != self.n_features_in_:
            raise ValueError(f"Expected {self.n_features_in_} features, got {X.shape[1]}")
        return X

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(n_samples, n_classes) class probabilities (libsvm's pairwise-coupled Platt scaling)."""
        X = self._check(X)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            return self.svc_.predict_proba(self.scaler_.transform(X))

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        X = self._check(X)
        return self.svc_.decision_function(self.scaler_.transform(X))

    def predict(self, X: np.ndarray, min_confidence: float = 0.0) -> tuple[list[str], np.ndarray]:
        """Labels (arg-max probability, `UNKNOWN` below ``min_confidence``) and their probabilities."""
        if len(np.atleast_2d(X)) == 0:
            return [], np.zeros(0)
        p = self.predict_proba(X)
        k = p.argmax(axis=1)
        conf = p[np.arange(len(k)), k]
        labels = [str(self.classes_[i]) if c >= min_confidence else UNKNOWN for i, c in zip(k, conf)]
        return labels, conf

    # ------------------------------------------------------------------ parameters

    def to_params(self) -> dict[str, Any]:
        """Every number needed to rebuild the model exactly (arrays and plain values)."""
        svc = self.svc_
        return {
            "classes": [str(c) for c in self.classes_],
            "feature_names": list(self.feature_names),
            "feature_set": self.feature_set,
            "scaler_mean": np.asarray(self.scaler_.mean_, dtype=np.float64),
            "scaler_scale": np.asarray(self.scaler_.scale_, dtype=np.float64),
            "scaler_var": np.asarray(self.scaler_.var_, dtype=np.float64),
            "scaler_n_samples_seen": int(self.scaler_.n_samples_seen_),
            "C": float(svc.C),
            "gamma": float(svc._gamma),
            "gamma_param": str(svc.gamma),
            "support": np.asarray(svc.support_, dtype=np.int32),
            "support_vectors": np.asarray(svc.support_vectors_, dtype=np.float64),
            "n_support": np.asarray(svc._n_support, dtype=np.int32),
            "dual_coef": np.asarray(svc._dual_coef_, dtype=np.float64),
            "intercept": np.asarray(svc._intercept_, dtype=np.float64),
            "prob_a": np.asarray(svc._probA, dtype=np.float64),
            "prob_b": np.asarray(svc._probB, dtype=np.float64),
            "n_train": int(svc.shape_fit_[0]),
            "random_state": int(self.random_state),
            "cv_accuracy": float(getattr(self, "cv_accuracy_", float("nan"))),
            "cv_confusion": np.asarray(getattr(self, "cv_confusion_", np.zeros((0, 0))), dtype=np.int64),
        }

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> ClusterClassifier:
        """Rebuild a fitted classifier from `to_params` output (predictions identical)."""
        from sklearn.preprocessing import StandardScaler
        from sklearn.svm import SVC

        obj = cls(feature_names=tuple(p["feature_names"]), feature_set=str(p["feature_set"]),
                  random_state=int(p.get("random_state", 0)))
        classes = np.asarray(p["classes"], dtype=object).astype(str)
        n_feat = int(np.asarray(p["scaler_mean"]).size)
        sc = StandardScaler()
        sc.mean_ = np.asarray(p["scaler_mean"], dtype=np.float64)
        sc.scale_ = np.asarray(p["scaler_scale"], dtype=np.float64)
        sc.var_ = np.asarray(p["scaler_var"], dtype=np.float64)
        sc.n_samples_seen_ = int(p["scaler_n_samples_seen"])
        sc.n_features_in_ = n_feat
        gamma = float(p["gamma"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            svc = SVC(kernel="rbf", C=float(p["C"]), gamma=gamma, probability=True, random_state=obj.random_state)
        dual = np.ascontiguousarray(p["dual_coef"], dtype=np.float64)
        intercept = np.ascontiguousarray(p["intercept"], dtype=np.float64)
        svc.support_ = np.ascontiguousarray(p["support"], dtype=np.int32)
        svc.support_vectors_ = np.ascontiguousarray(p["support_vectors"], dtype=np.float64)
        svc._n_support = np.ascontiguousarray(p["n_support"], dtype=np.int32)
        svc._dual_coef_ = dual
        svc._intercept_ = intercept
        binary = classes.size == 2
        svc.dual_coef_ = -dual if binary else dual
        svc.intercept_ = -intercept if binary else intercept
        svc._probA = np.ascontiguousarray(p["prob_a"], dtype=np.float64)
        svc._probB = np.ascontiguousarray(p["prob_b"], dtype=np.float64)
        svc._gamma = gamma
        svc.fit_status_ = 0
        svc.shape_fit_ = (int(p["n_train"]), n_feat)
        svc.classes_ = classes
        svc.class_weight_ = np.ones(classes.size, dtype=np.float64)
        svc._sparse = False
        svc.n_features_in_ = n_feat
        svc.n_iter_ = np.zeros(max(1, classes.size * (classes.size - 1) // 2), dtype=np.int32)
        obj.scaler_, obj.svc_ = sc, svc
        obj.classes_ = classes
        obj.n_features_in_ = n_feat
        obj.best_params_ = {"C": float(p["C"]), "gamma": gamma}
        obj.cv_accuracy_ = float(p.get("cv_accuracy", float("nan")))
        obj.cv_confusion_ = np.asarray(p.get("cv_confusion", np.zeros((0, 0))))
        return obj


def confusion_matrix(y_true, y_pred, classes) -> np.ndarray:
    """(n_classes, n_classes + 1) counts: rows true class, columns predicted class, last column
    predictions outside ``classes`` (e.g. `UNKNOWN`)."""
    index = {str(c): i for i, c in enumerate(classes)}
    m = np.zeros((len(classes), len(classes) + 1), dtype=np.int64)
    for t, p in zip(y_true, y_pred):
        if str(t) in index:
            m[index[str(t)], index.get(str(p), len(classes))] += 1
    return m
