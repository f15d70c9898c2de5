"""The shipped sample demonstrations: they ingest, are deterministic, and look like human grasps."""

from __future__ import annotations

import filecmp
import importlib.util
import json

import numpy as np
import pytest

from ks_cli.cli import main
from ks_cli.config import load_hand
from ks_cli.demos.model import PHASE_NAMES
from ks_cli.io.demos import load_demos


@pytest.fixture(scope="module")
def sample(repo_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("sample") / "demos.h5"
    demos_dir = repo_dir / "sample_data" / "demos"
    assert main(["ingest", str(demos_dir / "csv"), str(demos_dir / "bag"), "--out", str(out)]) == 0
    return load_demos(out)


def test_sample_data_ingests_with_objects_and_phases(sample, repo_dir):
    demos, info = sample
    meta = json.loads((repo_dir / "sample_data" / "demos" / "metadata.json").read_text())
    assert len(demos) == len(meta["demos"]) == 60
    assert {d.fmt for d in demos} == {"csv", "bag"}
    objects = {d.object for d in demos}
    assert objects == {f"{s}_{z}" for s in ("cube", "sphere", "cylinder") for z in "sml"} | {"egg", "ketchup", "grape"}
    for d in demos:
        assert list(d.phases) == list(PHASE_NAMES)
        assert 3.0 <= d.duration <= 6.5 and np.all(np.isfinite(d.object_size))
    egg = next(d for d in demos if d.object == "egg")
    assert np.allclose(egg.object_size, [0.043, 0.043, 0.057])
    assert info["rate"] == 100.0 and info["seed"] is None


def test_two_synergies_carry_85_percent(sample):
    demos, info = sample
    theta0 = np.asarray(info["hand"]["nominal"])
    C = np.vstack([d.q for d in demos]) - theta0  # postures minus the nominal posture (NOTES step 2)
    s = np.linalg.svd(C, compute_uv=False)
    explained = s**2 / np.sum(s**2)
    assert explained[:2].sum() >= 0.85
    assert explained[0] < 0.95  # not a single degenerate direction


def test_grasp_closure_follows_object_size(sample):
    demos, info = sample
    theta0 = np.asarray(info["hand"]["nominal"])
    fingers = [2, 3, 4, 5]

    def closure(name):
        vals = []
        for d in demos:
            if d.object == name:
                end = d.phases["grasp"][1]
                vals.append(np.mean(d.q[np.searchsorted(d.t, end), fingers] - theta0[fingers]))
        return np.mean(vals)

    assert closure("cube_s") > closure("cube_m") > closure("cube_l")
    assert closure("sphere_s") > closure("sphere_l")


def test_generator_is_deterministic(repo_dir, tmp_path):
    spec = importlib.util.spec_from_file_location("generate_demos", repo_dir / "sample_data" / "generate_demos.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    meta = mod.generate(tmp_path, mod.SEED)
    shipped = repo_dir / "sample_data" / "demos"
    assert meta["seed"] == json.loads((shipped / "metadata.json").read_text())["seed"]
    for f in sorted((tmp_path / "csv").iterdir())[:6]:
        assert filecmp.cmp(f, shipped / "csv" / f.name, shallow=False), f.name
    assert filecmp.cmp(tmp_path / "metadata.json", shipped / "metadata.json", shallow=False)
    size = sum(f.stat().st_size for f in shipped.rglob("*") if f.is_file())
    assert size < 3.5e6
    assert load_hand().joints == tuple(meta["joints"])
