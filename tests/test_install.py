"""The install: the lock covers pyproject.toml, and a built wheel works from any directory.

The wheel test prepares a fresh venv that sees the locked packages of the suite's own venv (installed by
``make`` from requirements.lock, hashes checked), builds the wheel there with the lock's build tools, installs
it and runs ``ks run-task egg --train`` from an empty temporary folder: the hand and task configs and the
sample data that ``--train`` needs must come from package data.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LOCK = REPO / "requirements.lock"
TOOLS = REPO / "pipelines" / "install-tools.in"


ROBOTS_LOCK = REPO / "requirements-robots.lock"


def _check(pyproject: Path, robots_lock: Path = ROBOTS_LOCK) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "pipelines" / "check_lock.py"), str(LOCK), str(pyproject),
                           str(TOOLS), "--extra", f"robots={robots_lock}"], capture_output=True, text=True)


def test_lock_covers_pyproject():
    res = _check(REPO / "pyproject.toml")
    assert res.returncode == 0, res.stderr


def test_lock_missing_a_dependency_is_refused_with_make_lock_advice(tmp_path):
    text = (REPO / "pyproject.toml").read_text()
    bad = tmp_path / "pyproject.toml"
    bad.write_text(text.replace('"rich>=13",', '"rich>=13",\n    "no-such-dependency-xyz>=1.0",'))
    res = _check(bad)
    assert res.returncode == 1
    assert "no-such-dependency-xyz" in res.stderr and "make lock" in res.stderr
    # a pin outside the declared range is refused too
    bad.write_text(text.replace('"numpy>=1.24",', '"numpy>=99",'))
    res = _check(bad)
    assert res.returncode == 1 and "numpy" in res.stderr and "does not admit" in res.stderr


def test_the_robots_extra_is_checked_against_its_own_lock(tmp_path):
    """The robots extra (robosuite, installed --no-deps: its numpy<2 pin cannot share the lock) must
    be pinned in requirements-robots.lock with a version the extra admits."""
    text = (REPO / "pyproject.toml").read_text()
    bad = tmp_path / "pyproject.toml"
    bad.write_text(text.replace('robots = ["robosuite>=1.5.2,<1.6"]', 'robots = ["robosuite>=1.6"]'))
    res = _check(bad)
    assert res.returncode == 1 and "requirements-robots.lock pins robosuite==" in res.stderr
    empty = tmp_path / "robots.lock"
    empty.write_text("# nothing\n")
    res = _check(REPO / "pyproject.toml", empty)
    assert res.returncode == 1 and "robosuite (robosuite>=1.5.2,<1.6) is not in" in res.stderr
    res = _check(REPO / "pyproject.toml", tmp_path / "missing.lock")
    assert res.returncode == 1 and "is missing: run `make lock`" in res.stderr


def _run(cmd: list[str], cwd: Path, timeout: float, env: dict | None = None) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert res.returncode == 0, f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res


#: Words of a build back-end's deprecation notice (setuptools prints "... is deprecated", "By
#: 2027-Feb-18, you need to update your project ..."): a build that prints one fails the test, so
#: that the canary (`make test-latest`, newest build tools) hears of the next one early.
DEPRECATION = re.compile(r"deprecat|no longer be supported", re.IGNORECASE)


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_runs_a_task_from_an_empty_directory(tmp_path):
    """As a user would: a fresh venv with the lock's packages (its pip, setuptools and wheel included), the
    wheel built there with those build tools (``KS_LATEST_BUILD_TOOLS=1``, set by
    `make test-latest`: their newest releases instead), installed, and run from an empty folder."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    # The lock's packages (pip, setuptools and wheel included) come from the venv this suite runs in, which
    # `make` installed from the same lock with its hashes checked: a path line in a .pth file (its own .pth
    # files, such as the repository's editable install, are not run), so that the wheel is the one package
    # installed here (installing the lock again took 46-79 s).
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp_path,
                     timeout=60).stdout.strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "ks-lock-deps.pth").write_text("".join(f"{d}\n" for d in sorted(deps)), encoding="utf-8")
    if os.environ.get("KS_LATEST_BUILD_TOOLS") == "1":
        _run([str(py), "-m", "pip", "install", "--quiet", "--upgrade", "pip", "setuptools", "wheel"], cwd=tmp_path,
             timeout=600)
    dist = tmp_path / "dist"
    build = _run([str(py), "-m", "pip", "wheel", "--verbose", "--no-deps", "--no-build-isolation", "-w", str(dist),
                  str(REPO)], cwd=tmp_path, timeout=300)
    notices = [line.strip() for line in (build.stdout + build.stderr).splitlines() if DEPRECATION.search(line)]
    assert not notices, f"the build printed deprecation notices: {notices[:5]}"
    wheel = next(dist.glob("ks_cli-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for needed in ("ks_cli/data/hand.toml", "ks_cli/data/egg.toml", "ks_cli/data/ketchup.toml",
                   "ks_cli/data/grape.toml", "ks_cli/data/sample/clouds/train_dataset.h5",
                   "ks_cli/data/studies/trial-report.toml"):
        assert needed in names, needed
    assert any(n.startswith("ks_cli/data/sample/demos/csv/") and n.endswith(".csv") for n in names)
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    _run([str(py), "-m", "pip", "install", "--quiet", "--no-deps", "--force-reinstall", str(wheel)], cwd=tmp_path,
         timeout=300)
    check = subprocess.run([str(py), "-m", "pip", "check"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    broken = [line for line in check.stdout.splitlines()   # robosuite's own dependencies aside, as `make` does
              if not line.startswith(("robosuite ", "No broken requirements"))]
    assert not broken, broken

    work = tmp_path / "empty"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("KS_")}
    env["MPLBACKEND"] = "Agg"
    where = _run([str(py), "-c", "import ks_cli; print(ks_cli.__file__)"], cwd=work, timeout=120, env=env)
    assert str(REPO) not in where.stdout and str(env_dir) in where.stdout
    res = _run([str(env_dir / "bin" / "ks"), "run-task", "egg", "--train", "--train-dir", "train", "--out", "run.h5",
                "--json"], cwd=work, timeout=900, env=env)
    summary = json.loads(res.stdout)
    assert summary["success"] is True, summary
    assert (work / "run.h5").is_file() and (work / "train" / "model.h5").is_file()
    listed = _run([str(env_dir / "bin" / "ks"), "study", "--list", "--json"], cwd=work, timeout=300, env=env)
    assert "trial-report" in {s["name"] for s in json.loads(listed.stdout)}
