"""The same seed gives the same episode: a seeded egg episode in both actuation modes against the
committed regression file (written by the pre-optimisation code, main 4e75424).

The speed work on the control step (vectorised contacts, lean norms and IK, one pass over the
finger chains) keeps every floating-point operation of the reference code, so the outcomes are
equal to round-off (the tolerance, 1e-9 relative, only admits another platform's last bits; a
changed control law moves these numbers by far more). A deliberate behaviour change (a new
default, a config change) must regenerate the file:

    .venv/bin/python tests/test_episode_regression.py --regen
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

REGRESSION = Path(__file__).parent / "regression" / "episode_outcomes.json"
FLOATS = ("grip_force_peak", "grip_force_mean", "peak_object_force", "place_error", "sim_time")


def _outcomes(model_path: Path) -> dict:
    from ks_cli.config import load_hand
    from ks_cli.control.synergy import reference_from_model
    from ks_cli.io.synergy_model import load_synergy_model
    from ks_cli.sim.task_config import load_task_config
    from ks_cli.tasks.rollout import EpisodeOptions, run_episode

    ref = reference_from_model(load_synergy_model(model_path), "egg")
    rows = {}
    for act in ("position", "current"):
        r = run_episode(load_task_config("egg"), load_hand(), ref, None,
                        EpisodeOptions(perception=False, randomize=True, seed=3, actuation=act, log_rate=50.0))
        m = r.metrics
        rows[act] = {"success": r.success, "failure": r.failure, "control_steps": int(m["control_steps"]),
                     **{k: float(m[k]) for k in FLOATS}}
    return {"task": "egg", "seed": 3, "randomize": True, "perception": False, "episodes": rows}


@pytest.mark.slow
def test_seeded_egg_episodes_equal_the_regression_file(model_path):
    want = json.loads(REGRESSION.read_text())
    got = _outcomes(model_path)
    for act, w in want["episodes"].items():
        g = got["episodes"][act]
        assert (g["success"], g["failure"], g["control_steps"]) == (w["success"], w["failure"], w["control_steps"]), act
        for k in FLOATS:
            assert g[k] == pytest.approx(w[k], rel=1e-9, abs=1e-12), (act, k)


if __name__ == "__main__" and "--regen" in sys.argv:
    import tempfile

    from ks_cli.cli import main

    d = Path(tempfile.mkdtemp())
    repo = Path(__file__).resolve().parents[1]
    assert main(["ingest", str(repo / "sample_data" / "demos" / "csv"), "--out", str(d / "demos.h5")]) == 0
    assert main(["fit", str(d / "demos.h5"), "--out", str(d / "model.h5")]) == 0
    REGRESSION.write_text(json.dumps(_outcomes(d / "model.h5"), indent=1) + "\n")
    print(f"wrote {REGRESSION}")
