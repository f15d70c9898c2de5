"""``ks train-svm``: the RBF-SVM object classifier (`ks_cli.perception.classifier`) from labelled clouds."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np
import typer

from ks_cli.commands._common import (
    console,
    force_option,
    json_option,
    out_option,
    print_json,
    seed_option,
)
from ks_cli.commands._perception_options import (
    confusion_table,
    parse_floats,
    perception_params,
    progress_bar,
    with_perception_options,
)
from ks_cli.errors import KsError


@with_perception_options
def train_svm_cmd(
    dataset: Path = typer.Argument(..., help="A cloud_dataset artifact (ks simulate-scenes) or a folder of "
                                   "per-label cluster files LABEL/*.pcd|ply|npy|xyz (base frame, z up, metres)."),
    out: Path = out_option("classifier.h5", "Output classifier artifact (HDF5)."),
    force: bool = force_option(),
    as_json: bool = json_option(),
    seed: int = seed_option(0),
    cv: int = typer.Option(5, "--cv", min=2, help="Folds of the stratified cross-validation choosing C and gamma."),
    viewpoint: str = typer.Option("0.12,0,1.30", "--viewpoint", metavar="X,Y,Z",
                                  help="Folder input only: sensor position (m) the clusters were seen from."),
    perception: Optional[dict[str, Any]] = None,  # the shared perception options (with_perception_options)
) -> None:
    """Train the RBF-SVM object classifier (C, gamma by stratified cross-validation).

    A dataset's scenes go through the same segmentation as ks perceive (the perception options
    below); each cluster that is mostly one ground-truth object becomes a training sample.
    Prints the cross-validated accuracy and confusion matrix; stores the model as parameters.
    """
    from ks_cli.artifacts import check_output, input_record
    from ks_cli.io.classifier import save_classifier
    from ks_cli.perception.classifier import ClusterClassifier
    from ks_cli.perception.evaluation import training_samples
    from ks_cli.perception.features import FEATURE_NAMES, FEATURE_SET, cluster_features
    from ks_cli.perception.io import read_label_folder

    check_output(out, force)
    # the dataset's clouds are in the base frame: up is +z unless given
    params = perception_params(perception, seed, extrinsic_given=True)
    if not dataset.exists():
        raise KsError("no such dataset file or folder", dataset)
    if dataset.is_dir():
        vp = np.asarray(parse_floats(viewpoint, 3, "--viewpoint"))
        items = read_label_folder(dataset)
        X, y = [], []
        for label, pts, _ in items:
            if len(pts) < 5:
                continue
            table = np.array([0.0, 0.0, 1.0, -(pts[:, 2].min() - params.plane_threshold)])
            X.append(cluster_features(pts, table, vp, normal_radius=params.normal_radius,
                                      fpfh_radius=params.fpfh_radius, fpfh_voxel=params.fpfh_voxel))
            y.append(label)
        X = np.asarray(X)
        source = "folder"
    else:
        from ks_cli.io.cloud_dataset import read_cloud_dataset

        scenes = read_cloud_dataset(dataset)
        with progress_bar() as prog:
            task = prog.add_task("extracting clusters", total=len(scenes))
            X, y, _ = training_samples(scenes, params, progress=lambda i: prog.advance(task))
        source = "cloud_dataset"
    if len(y) == 0:
        raise KsError("no training clusters found (check the perception options)", dataset)
    clf = ClusterClassifier(cv=cv, random_state=seed, feature_names=FEATURE_NAMES, feature_set=FEATURE_SET)
    try:
        clf.fit(X, y)
    except ValueError as exc:
        raise KsError(str(exc), dataset) from None
    config = {"perception": params.to_dict(), "cv": cv, "source": source, "C_grid": list(clf.C_grid),
              "gamma_grid": [str(g) for g in clf.gamma_grid]}
    save_classifier(out, clf, X=X, y=y, config=config, inputs=[input_record(dataset)], seed=seed, force=force)
    classes = [str(c) for c in clf.classes_]
    counts = {c: int(sum(1 for v in y if v == c)) for c in classes}
    summary = {"out": str(out), "n_samples": len(y), "samples_per_class": counts, "classes": classes,
               "cv_accuracy": clf.cv_accuracy_, "best_params": {k: float(v) if not isinstance(v, str) else v
                                                                for k, v in clf.best_params_.items()},
               "confusion_matrix": clf.cv_confusion_[:, :len(classes)].tolist()}
    if as_json:
        print_json(summary)
    else:
        console.print(confusion_table("cross-validated confusion matrix", classes, clf.cv_confusion_[:, :len(classes)]))
        console.print(f"wrote {out}: {len(y)} samples, {len(classes)} classes, cross-validated accuracy "
                      f"{clf.cv_accuracy_:.3f} (C={clf.best_params_['C']}, gamma={clf.best_params_['gamma']})")
