"""Real bags recorded by others (``../shared/real_demos``; skipped when absent)."""

from __future__ import annotations

import numpy as np
import pytest

from ks_cli.cli import main
from ks_cli.io.demos import load_demos

ALLEGRO_MAP = ("joint_12.0=thumb_rotation,joint_13.0=thumb_flexion,joint_1.0=index,joint_5.0=middle,"
               "joint_9.0=ring,joint_10.0=little")
ARM_MAP = ("shoulder_pan_joint=thumb_rotation,shoulder_lift_joint=thumb_flexion,upperarm_roll_joint=index,"
           "elbow_flex_joint=middle,forearm_roll_joint=ring,wrist_flex_joint=little")


def _ingest(capsys, *args) -> tuple[int, str]:
    code = main(["ingest", *map(str, args)])
    return code, capsys.readouterr().err.strip()


def test_allegro_bag_foreign_joints_refused_then_mapped(real_demos_dir, tmp_path, capsys):
    bag = real_demos_dir / "allegro_grasp_synergy" / "allegro.bag"
    out = tmp_path / "allegro.h5"
    code, err = _ingest(capsys, bag, "--out", out)
    assert code == 2 and str(bag) in err and "/allegroHand_0/joint_states" in err
    code, err = _ingest(capsys, bag, "--out", out, "--topic", "/allegroHand_0/joint_states")
    assert code == 2 and str(bag) in err and "joint_15.0" in err and "--joint-map" in err and "\n" not in err
    assert not out.exists()
    code, err = _ingest(capsys, bag, "--out", out, "--topic", "allegroHand_0/joint_states", "--joint-map", ALLEGRO_MAP)
    assert code == 0, err
    (d,), info = load_demos(out)
    assert d.duration == pytest.approx(12.17, abs=0.05) and np.allclose(np.diff(d.t), 0.01)
    assert len(info["config"]["ignored_joints"][str(bag)]) == 10
    assert np.ptp(d.q[:, 2]) > 0.1  # the index finger moves


def test_fetch_nested_joint_state_with_zero_stamps(real_demos_dir, tmp_path, capsys):
    bag = real_demos_dir / "ros_bags" / "fetch_calibration_captures_2015.bag"
    out = tmp_path / "fetch.h5"
    code, err = _ingest(capsys, bag, "--out", out, "--topic", "calibration_joint_states")
    assert code == 2 and str(bag) in err and "shoulder_pan_joint" in err
    code, err = _ingest(capsys, bag, "--out", out, "--topic", "calibration_joint_states", "--joint-map", ARM_MAP)
    assert code == 0, err
    assert "record times" in err  # header stamps are zero
    (d,), _ = load_demos(out)
    assert d.duration > 60 and d.q.shape[1] == 6


def test_ubr1_sparse_captures(real_demos_dir, tmp_path, capsys):
    bag = real_demos_dir / "ros_bags" / "ubr1_calibration_poses_2014.bag"
    out = tmp_path / "ubr1.h5"
    code, err = _ingest(capsys, bag, "--out", out, "--topic", "/calibration_joint_states", "--joint-map", ARM_MAP,
                        "--rate", "10")
    assert code == 0, err
    (d,), _ = load_demos(out)
    assert d.duration == pytest.approx(617.3, abs=1.0)
