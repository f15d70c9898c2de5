"""The calibration sweeps' winner rules and candidate configs (no simulation)."""

from __future__ import annotations

import pytest

from ks_cli.sim.task_config import load_task_config
from ks_cli.tasks.calibration import _band, best_regulation, best_squeeze, regulation_table_rows, with_regulation


def _row(fmin: float, fmax: float, lim: float, k: int, n: int = 40) -> dict:
    return {"force_min": fmin, "force_max": fmax, "force_limit": lim, "success_rate": k / n, "successes": k,
            "failures": {"dropped": n - k} if k < n else {}, "grip_force_mean_range": [0.5, 0.9],
            "grip_force_peak_range": None, "peak_object_force_range": [0.6, 1.2]}


def test_best_regulation_highest_success_then_lighter_grip():
    rows = [_row(0.8, 1.5, 3.0, 30), _row(0.5, 1.0, 3.0, 38), _row(0.5, 1.0, 1.7, 38), _row(0.4, 0.8, 3.0, 37)]
    assert best_regulation(rows) is rows[2]          # 38 ties: same band, the lower limit prior wins
    rows.append(_row(0.3, 1.0, 3.0, 38))             # same top, lower floor: lighter
    assert best_regulation(rows) is rows[-1]
    rows.append(_row(0.8, 1.5, 3.0, 39))             # more successes beat a lighter grip
    assert best_regulation(rows) is rows[-1]


def test_best_squeeze_ties_to_the_smaller():
    rows = [{"squeeze": 0.006, "success_rate": 1.0}, {"squeeze": 0.002, "success_rate": 1.0},
            {"squeeze": 0.004, "success_rate": 0.9}]
    assert best_squeeze(rows)["squeeze"] == 0.002


def test_with_regulation_changes_only_the_band_and_the_prior():
    cfg = load_task_config("grape")
    c = with_regulation(cfg, 0.4, 0.8, 1.7)
    assert (c.grasp.force_min, c.grasp.force_max, c.object.force_limit) == (0.4, 0.8, 1.7)
    assert c.grasp.open_loop_squeeze == cfg.grasp.open_loop_squeeze and c.seeds == cfg.seeds
    with pytest.raises(ValueError, match="force_min <= force_max"):
        with_regulation(cfg, 1.0, 0.5, 1.7)
    with pytest.raises(ValueError, match="force_limit"):
        with_regulation(cfg, 0.4, 0.8, 0.0)


def test_band_argument_and_table_row():
    import argparse

    assert _band("0.5:1.0") == (0.5, 1.0)
    for bad in ("0.5", "a:b", "1.0:0.5", "0:1"):
        with pytest.raises(argparse.ArgumentTypeError):
            _band(bad)
    res = {"task": "grape", "n": 40, "rows": [_row(0.5, 1.0, 1.7, 39)],
           "best": {"force_min": 0.5, "force_max": 1.0, "force_limit": 1.7}}
    assert regulation_table_rows(res) == ["| grape | 0.5-1 | 1.7 | 39/40 (1 dropped) | 0.50-0.90 | - | 0.60-1.20 | stored |"]


def test_squeeze_table_row():
    from ks_cli.tasks.calibration import sweep_table_row

    res = {"task": "grape", "n": 40, "best": 0.002,
           "rows": [{"squeeze": 0.002, "successes": 40, "failures": {}, "grip_force_mean_range": [0.5, 1.25]},
                    {"squeeze": 0.006, "successes": 37, "failures": {"broken": 3}}]}
    assert sweep_table_row(res) == "| grape | 2 mm: 40/40, grip 0.50-1.25 N | 6 mm: 37/40 (3 broken) | 2 mm |"
