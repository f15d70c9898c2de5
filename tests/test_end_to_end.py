"""The whole pipeline from the shipped sample data to task results, as `make demo` / `make egg`
run it: ingest -> fit -> evaluate-kernels, train-svm -> perceive, run-task egg / ketchup / grape
with the simulated camera, perception and tactile regulation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ks_cli.cli import main

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory, repo_dir: Path) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("e2e")
    sd = repo_dir / "sample_data"
    paths = {k: out / f"{k}.h5" for k in ("demos", "model", "classifier", "scene", "kernels")}
    assert main(["ingest", str(sd / "demos" / "csv"), str(sd / "demos" / "bag"), "--out", str(paths["demos"])]) == 0
    assert main(["fit", str(paths["demos"]), "--out", str(paths["model"]), "--seed", "0"]) == 0
    assert main(["train-svm", str(sd / "clouds" / "train_dataset.h5"), "--out", str(paths["classifier"]),
                 "--seed", "0"]) == 0
    return paths


def test_perceive_and_kernels(built: dict[str, Path], repo_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sd = repo_dir / "sample_data" / "clouds"
    capsys.readouterr()
    assert main(["perceive", str(sd / "scene_000.pcd"), "--extrinsic", str(sd / "scene_000_extrinsic.json"),
                 "--classifier", str(built["classifier"]), "--out", str(built["scene"]), "--json"]) == 0
    scene = json.loads(capsys.readouterr().out)
    truth = json.loads((sd / "scene_000_extrinsic.json").read_text())
    assert len(scene["objects"]) == len(truth["objects"])
    for obj in truth["objects"]:  # every true object found, labelled right, within 2 cm
        near = min(scene["objects"], key=lambda o: np.linalg.norm(np.subtract(o["centroid"][:2], obj["position"][:2])))
        assert near["label"] == obj["label"]
        assert np.linalg.norm(np.subtract(near["centroid"][:2], obj["position"][:2])) < 0.02
    assert main(["evaluate-kernels", str(built["model"]), "--out", str(built["kernels"]), "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert table  # the Table II figures are checked in tests/test_fit_sample.py


@pytest.mark.parametrize("task,actuation", [("egg", "current"), ("grape", "current"), ("ketchup", "position"),
                                            ("ketchup", "current")])
def test_task_succeeds_with_tactile_regulation(task: str, actuation: str, built: dict[str, Path], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    model = built["model"]   # 2 synergies at 85 %: also the grape's (docs/tasks.md)
    capsys.readouterr()
    code = main(["run-task", task, "--model", str(model), "--classifier", str(built["classifier"]), "--seed", "0",
                 "--actuation", actuation, "--out", str(tmp_path / "run.h5"), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0, doc.get("reason")
    m = doc["metrics"]
    assert doc["success"] is True and not m.get("dropped")
    assert m["grip_force_peak"] > 0.5
    if task == "egg":
        assert not m["broken"] and m["place_error"] < 0.01
        assert 2.0 < m["grip_force_mean"] < 3.6  # paper: about 2.4-3.2 N
    if task == "ketchup":
        assert 2.0 < m["grip_force_mean"] < 4.6  # paper: about 2.4-4.3 N
