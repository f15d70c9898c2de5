"""Perception on scenes with per-point ground truth (simulated datasets): `match_clusters`,
`training_samples` (labelled feature vectors for the SVM) and `evaluate_scenes` (accuracy,
confusion matrix and centroid errors on held-out scenes).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ks_cli.perception.classifier import ClusterClassifier, confusion_matrix
from ks_cli.perception.features import FEATURE_NAMES
from ks_cli.perception.params import PerceptionParams
from ks_cli.perception.pipeline import perceive
from ks_cli.perception.result import PerceivedObject, PerceptionResult


def match_clusters(result: PerceptionResult, scene_points: np.ndarray, scene_instance: np.ndarray,
                   min_purity: float = 0.8) -> list[int]:
    """Ground-truth instance of each perceived object (majority of its points' nearest scene
    points; -1 when the majority is below ``min_purity`` or is not an object)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(scene_points, dtype=np.float64))
    out = []
    for obj in result.objects:
        _, nn = tree.query(obj.points, k=1)
        inst = np.asarray(scene_instance)[nn]
        vals, counts = np.unique(inst, return_counts=True)
        k = int(np.argmax(counts))
        out.append(int(vals[k]) if vals[k] >= 0 and counts[k] >= min_purity * len(inst) else -1)
    return out


def training_samples(scenes: Sequence[Any], params: PerceptionParams = PerceptionParams(),
                     progress=None) -> tuple[np.ndarray, list[str], list[tuple[int, int]]]:
    """Labelled feature vectors from scenes with per-point ground truth.

    Each scene (``points``, ``instance``, ``labels``, ``camera_pose``; a `RenderedScene` or the
    same fields read from a dataset) goes through the pipeline; each cluster whose points are
    mostly one object becomes a sample labelled with that object's class.

    Returns
    -------
    X : (n_samples, n_features); y : labels; where : (scene index, object index) of each sample.
    """
    X, y, where = [], [], []
    for s, sc in enumerate(scenes):
        res = perceive(sc.points, params, None, viewpoint=sc.camera_pose[:3, 3], compute_features=True)
        for obj, inst in zip(res.objects, match_clusters(res, sc.points, sc.instance)):
            if inst >= 0:
                X.append(obj.features)
                y.append(sc.labels[inst])
                where.append((s, inst))
        if progress is not None:
            progress(s)
    return (np.asarray(X) if X else np.zeros((0, len(FEATURE_NAMES)))), y, where


def evaluate_scenes(scenes: Sequence[Any], classifier: ClusterClassifier | None,
                    params: PerceptionParams = PerceptionParams()) -> dict[str, Any]:
    """Detection, classification and centroid accuracy on scenes with ground truth.

    Every ground-truth object counts: one that no cluster matches is a miss (predicted
    ``missed``). Returns a dict with ``accuracy`` / ``confusion`` (all objects and unoccluded
    ones), per-object ``centroid_error`` / ``centroid_raw_error`` (m) and the class list.
    """
    classes = sorted({lab for sc in scenes for lab in sc.labels})
    rows = []
    for s, sc in enumerate(scenes):
        res = perceive(sc.points, params, classifier, viewpoint=sc.camera_pose[:3, 3])
        match = match_clusters(res, sc.points, sc.instance)
        found: dict[int, PerceivedObject] = {}
        for obj, inst in zip(res.objects, match):
            if inst >= 0 and (inst not in found or obj.n_points > found[inst].n_points):
                found[inst] = obj
        for k, lab in enumerate(sc.labels):
            obj = found.get(k)
            rows.append({
                "scene": s, "object": k, "label": lab, "unoccluded": bool(sc.unoccluded[k]),
                "predicted": obj.label if obj is not None else "missed",
                "centroid_error": float(np.linalg.norm(obj.centroid - sc.positions[k])) if obj else float("nan"),
                "centroid_raw_error": float(np.linalg.norm(obj.centroid_raw - sc.positions[k])) if obj else float("nan"),
            })
    def _acc(sel):
        return float(np.mean([r["label"] == r["predicted"] for r in sel])) if sel else float("nan")
    unocc = [r for r in rows if r["unoccluded"]]
    return {
        "classes": classes,
        "rows": rows,
        "n_objects": len(rows),
        "n_unoccluded": len(unocc),
        "accuracy": _acc(rows),
        "accuracy_unoccluded": _acc(unocc),
        "confusion": confusion_matrix([r["label"] for r in rows], [r["predicted"] for r in rows], classes),
        "confusion_unoccluded": confusion_matrix([r["label"] for r in unocc], [r["predicted"] for r in unocc], classes),
        "centroid_error_unoccluded": np.array([r["centroid_error"] for r in unocc]),
        "centroid_raw_error_unoccluded": np.array([r["centroid_raw_error"] for r in unocc]),
    }
