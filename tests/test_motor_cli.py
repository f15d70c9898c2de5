"""`ks calibrate-motor` and `ks run-task --motor-model` (in-process)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ks_cli.artifacts import read_artifact
from ks_cli.cli import app, main
from ks_cli.config import load_hand
from ks_cli.control.motor import ForceToCurrentMLP, calibration_features
from ks_cli.io.motor_model import load_motor_model, save_motor_model

runner = CliRunner()


@pytest.fixture(scope="module")
def motor_run(tmp_path_factory):
    """A small calibration (40 presses) through the command, with its --json document."""
    out = tmp_path_factory.mktemp("motor") / "motor.h5"
    res = runner.invoke(app, ["calibrate-motor", "--out", str(out), "--samples", "40", "--seed", "3", "--json"])
    assert res.exit_code == 0, res.output
    return out, json.loads(res.stdout)




def test_calibrate_motor_artifact(motor_run):
    out, doc = motor_run
    hand = load_hand()
    assert doc["n_samples"] == 40 and doc["seed"] == 3 and doc["joints"] == list(hand.joints)
    val = np.array([doc["val_rmse"][j] for j in hand.joints])
    assert np.all(np.isfinite(val)) and np.all(val > 0) and val.max() < 0.3   # A; currents reach ~1 A
    assert np.isfinite(doc["val_r2"]) and doc["val_r2"] > 0.5
    art = read_artifact(out, "motor_model")
    assert art.attrs["seed"] == 3
    np.testing.assert_allclose(art.tree["fit"]["val_rmse"], val)
    assert art.tree["fit"]["@units"]["val_rmse"] == "A"
    # the stored calibration + seed reproduce the stored network exactly
    mlp, _ = load_motor_model(out, hand)
    cal = art.tree["calibration"]
    X = calibration_features(cal["readings"], cal["theta"])
    refit = ForceToCurrentMLP(seed=3).fit(X, cal["current"])
    np.testing.assert_array_equal(mlp.predict(X), refit.predict(X))
    np.testing.assert_array_equal(mlp.val_rmse_, refit.val_rmse_)


def test_calibrate_motor_bad_input(motor_run, capsys):
    out, _ = motor_run
    assert main(["calibrate-motor", "--out", str(out), "--samples", "40"]) == 2      # exists, no --force
    assert "--force" in capsys.readouterr().err
    assert main(["calibrate-motor", "--out", str(out.with_name("x.h5")), "--samples", "5"]) == 2
    assert "--samples must be >= 10" in capsys.readouterr().err


def test_run_task_with_motor_model(model_path, motor_run, tmp_path):
    from ks_cli.io.task_run import read_task_run

    motor, doc = motor_run
    out = tmp_path / "run.h5"
    res = runner.invoke(app, ["run-task", "egg", "--model", str(model_path), "--no-perception",
                              "--motor-model", str(motor), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    m = json.loads(res.stdout)["metrics"]
    assert m["motor_model_rmse"] == pytest.approx(doc["val_rmse_mean"])
    assert 0.05 < m["motor_current_peak"] < 1.5                    # A: a 68 g egg, not a saturated motor
    assert np.isfinite(m["motor_current_rms_diff"]) and m["motor_current_rms_diff"] < 0.3
    run = read_task_run(out)
    s = run["series"]
    T = s["t"].shape[0]
    assert s["motor_current"].shape == (T, 6) == s["motor_current_analytic"].shape
    assert np.all(np.isfinite(s["motor_current"])) and np.all(np.isfinite(s["motor_current_analytic"]))
    assert run["metrics"]["motor_current_peak"] == pytest.approx(np.abs(s["motor_current"]).max())
    units = read_artifact(out, "task_run").tree["series"]["@units"]
    assert units["motor_current"] == "A" and units["motor_current_analytic"] == "A"


def test_motor_model_of_another_hand_exit_2(model_path, motor_run, tmp_path, capsys):
    motor, _ = motor_run
    hand = load_hand()
    mlp, params = load_motor_model(motor, hand)
    other = dataclasses.replace(hand, joints=tuple(f"j{i}" for i in range(hand.n_joints)))
    bad = save_motor_model(tmp_path / "other.h5", mlp, other, params, seed=0)
    out = tmp_path / "run.h5"
    code = main(["run-task", "egg", "--model", str(model_path), "--no-perception", "--motor-model", str(bad),
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert "made for the joints" in err and str(bad) in err
    assert not out.exists()
