"""Shared fixtures: the ``shared/`` folder of real data recorded by others (skip when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("KS_SHARED_DIR", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def repo_dir() -> Path:
    return REPO


def _present(folder: Path) -> Path:
    """The folder, or skip the test when it is absent (recorded data is not in the repository)."""
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    return folder


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return _present(SHARED)


@pytest.fixture(scope="session")
def real_demos_dir(shared_dir: Path) -> Path:
    return _present(shared_dir / "real_demos")


@pytest.fixture(scope="session")
def real_clouds_dir(shared_dir: Path) -> Path:
    return _present(shared_dir / "real_clouds")


@pytest.fixture(scope="session")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synergy model fitted on the shipped sample demonstrations (ingest -> fit), built once."""
    from ks_cli.cli import main

    csv = REPO / "sample_data" / "demos" / "csv"
    if not csv.is_dir():
        pytest.skip("sample demonstrations are absent")
    d = tmp_path_factory.mktemp("sample_model")
    demos, model = d / "demos.h5", d / "model.h5"
    assert main(["ingest", str(csv), "--out", str(demos)]) == 0
    assert main(["fit", str(demos), "--out", str(model)]) == 0
    return model
