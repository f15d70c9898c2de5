"""The soft-produce close: a speed-capped close for every arm, a guarded close for touch.

A soft grape (true break limit 0.6 N x U(0.9, 1.1), the ``soft`` study condition) is crushed by the
plan's min-jerk close, which meets the berry at ~0.9 rad/s and runs the fingers on to the planned
grasp posture e_g in position mode before any force regulation (peak object force 0.55-0.86 N at the
close). With the soft-produce config's (``ks_cli/data/grape_soft.toml``) ``[grasp] close_speed`` (0.3 rad/s)
and ``contact_force`` (0.1 N) the
close stops at the first sensed contact (0.10-0.22 N at the close on calibration seeds 1000-1039)
and the force loop, capped at 0.8 x the soft class's 0.5 N prior, takes over from there.
"""

from __future__ import annotations

import dataclasses

import pytest


def _soft_grape(model_path, regulation: str, seed: int, *, plan_close: bool = False):
    from ks_cli.config import load_hand
    from ks_cli.control.synergy import reference_from_model
    from ks_cli.io.synergy_model import load_synergy_model
    from ks_cli.resources import data_path
    from ks_cli.studies.conditions import CONDITIONS
    from ks_cli.tasks.rollout import EpisodeOptions, run_episode
    from ks_cli.tasks.task_config import load_task_config

    cfg = load_task_config("grape", data_path("grape_soft.toml"))
    grasp = dataclasses.replace(cfg.grasp, regulation=regulation)
    if plan_close:   # the plan's close: min-jerk, uncapped, unguarded (the slip regulator's floor guard aside)
        grasp = dataclasses.replace(grasp, close_speed=0.0, contact_force=0.0)
    cfg = dataclasses.replace(cfg, grasp=grasp, object=dataclasses.replace(cfg.object, force_limit=0.5))
    hand = load_hand()
    opts = EpisodeOptions(perception=False, randomize=True, seed=seed, log_rate=50.0)
    cfg, hand, opts = CONDITIONS["soft"].apply(cfg, hand, opts, 0.6)
    ref = reference_from_model(load_synergy_model(model_path), "grape")
    return run_episode(cfg, hand, ref, None, opts)


@pytest.mark.slow
def test_the_capped_guarded_close_does_not_crush_a_soft_berry_that_the_plan_close_crushes(model_path):
    full = _soft_grape(model_path, "band", 1000, plan_close=True)
    capped = _soft_grape(model_path, "band", 1000)
    limit = full.metrics["true_force_limit"]
    assert 0.54 <= limit <= 0.66 and capped.metrics["true_force_limit"] == limit   # the same berry
    assert full.failure == "broken" and full.metrics["peak_object_force"] > limit
    assert capped.failure != "broken"
    assert capped.metrics["peak_object_force_hold"] < 0.9 * limit   # a margin, not a near miss
