"""Task benchmark: the egg episode with perception in the default actuation (current-driven
fingers, the calibrated force-to-current network in the loop), against the physics of the same
world, measured in the same run.

For each of ``--repeats`` runs of the same seeded episode it measures the wall time and splits it
by stage (`ks_cli.tasks.rollout.EpisodeResult.timing`), in microseconds per 2 ms control step:

* perception: the depth captures and the perception pipeline (twice an episode);
* controller: the control law (`ks_cli.tasks.control_step.ControlStep`: arm IK, hand law, currents);
* policy: the policy's other work (planning once, the plan's segments every step);
* physics: the ``mj_step`` calls;
* sensing: the environment's other work every step (contact sensors, tactile model, monitors, observation);
* other: the rest (model build, settling, the log, the loop).

Baselines of the same run: the episode's own physics time (the ratio episode wall / physics wall,
target <= 2.5x), and the physics-only real-time factor of the same world with the robot at home
and the command held (fewer contacts than the grasp: a faster world). The median run is reported;
the first episode of the process (which loads the compiled kernels) is not timed.

    python benchmarks/bench_task.py                 # 3 repeats (about a minute once the inputs exist)
    python benchmarks/bench_task.py --repeats 1     # a quick look
    python benchmarks/bench_task.py --full          # also position servos and no perception
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ks_cli.config import load_hand  # noqa: E402
from ks_cli.control.synergy import reference_from_model  # noqa: E402
from ks_cli.io.classifier import load_classifier  # noqa: E402
from ks_cli.io.motor_model import load_motor_model  # noqa: E402
from ks_cli.io.synergy_model import load_synergy_model  # noqa: E402
from ks_cli.tasks.rollout import EpisodeOptions, run_episode  # noqa: E402
from ks_cli.tasks.task_config import load_task_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
STAGES = ("perception", "controller", "policy", "physics", "sensing", "other")
#: Targets of issue 20: the episode at most 2.5x the wall time of its physics, >= 20x real time.
TARGET_RATIO, TARGET_RTF = 2.5, 20.0


def train_inputs(folder: Path) -> dict[str, Path]:
    """The ``--train`` artifacts of the shipped sample data (seed 5, as the trial report), reused."""
    from ks_cli.studies.training import train_from_sample

    return train_from_sample(folder, load_hand(), 5)


def physics_only_rtf(task: str, actuation: str, seed: int, steps: int = 4000) -> float:
    """Simulated seconds per wall second of ``mj_step`` alone in the episode's world (the robot at
    home, the command held)."""
    import mujoco

    from ks_cli.control.arm_kinematics import PANDA_HOME
    from ks_cli.tasks.rollout import build_env, episode_variation

    hand = load_hand()
    cfg, opt = load_task_config(task), EpisodeOptions(seed=seed, actuation=actuation, randomize=True)
    env = build_env(cfg, hand, opt, *episode_variation(cfg, opt))
    env.reset(PANDA_HOME, np.clip(hand.nominal, hand.lower, hand.upper), 0.2)
    m, d = env.model, env.data
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d, env.n_sub)
    return steps * env.dt / (time.perf_counter() - t0)


def episode(task: str, paths: dict[str, Path], *, perception: bool, actuation: str, seed: int = 5) -> dict:
    hand = load_hand()
    cfg = load_task_config(task)
    ref = reference_from_model(load_synergy_model(paths["model"]), cfg.object.kind)
    clf = load_classifier(paths["classifier"]) if perception else None
    net = load_motor_model(paths["motor"], hand)[0] if actuation == "current" else None
    res = run_episode(cfg, hand, ref, clf, EpisodeOptions(perception=perception, seed=seed, randomize=True,
                                                         actuation=actuation, motor_network=net))
    tm = res.timing
    steps = max(int(tm["steps"]), 1)
    return {"success": res.success, "sim_time_s": res.sim_time, "wall_time_s": res.wall_time,
            "real_time_factor": res.real_time_factor, "control_steps": steps,
            "wall_vs_physics": res.wall_time / max(tm["physics"], 1e-9),
            **{f"{k}_us_per_step": tm[k] / steps * 1e6 for k in STAGES}}


def measure(task: str, paths: dict[str, Path], repeats: int, *, perception: bool, actuation: str) -> dict:
    runs = [episode(task, paths, perception=perception, actuation=actuation) for _ in range(repeats)]
    med = sorted(runs, key=lambda r: r["wall_time_s"])[len(runs) // 2]
    phys = statistics.median(physics_only_rtf(task, actuation, 5) for _ in range(max(repeats, 1)))
    return {**med, "repeats": repeats, "rtf_all": [r["real_time_factor"] for r in runs],
            "ratio_all": [r["wall_vs_physics"] for r in runs],
            "physics_only_rtf": phys,
            "physics_only_vs_episode": phys / med["real_time_factor"]}


def report(name: str, v: dict) -> str:
    split = ", ".join(f"{k} {v[f'{k}_us_per_step']:.0f}" for k in STAGES)
    ok = "meets" if v["wall_vs_physics"] <= TARGET_RATIO else "misses"
    return (f"{name}: {v['sim_time_s']:.1f} s simulated in {v['wall_time_s']:.2f} s (median of {v['repeats']}) -> "
            f"{v['real_time_factor']:.1f}x real time (target >= {TARGET_RTF:g}x; runs {', '.join(f'{x:.1f}' for x in v['rtf_all'])}); "
            f"episode wall / its physics wall = {v['wall_vs_physics']:.2f} ({ok} the target <= {TARGET_RATIO:g}; runs "
            f"{', '.join(f'{x:.2f}' for x in v['ratio_all'])}); physics-only RTF of the world at rest "
            f"{v['physics_only_rtf']:.1f}x ({v['physics_only_vs_episode']:.2f}x the episode's); per 2 ms step (us): "
            f"{split}; success {v['success']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs of the seeded episode (the median is reported)")
    ap.add_argument("--full", action="store_true", help="also position servos, and no perception")
    ap.add_argument("--work", type=Path, default=REPO / "build" / "bench" / "train",
                    help="folder of the --train artifacts (built once, reused)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    paths = train_inputs(args.work)
    episode("egg", paths, perception=True, actuation="current")   # load the compiled kernels: not timed
    out: dict = {"load_average": os.getloadavg()[0]}
    out["egg_current_perception"] = measure("egg", paths, args.repeats, perception=True, actuation="current")
    if args.full:
        out["egg_position_perception"] = measure("egg", paths, args.repeats, perception=True, actuation="position")
        out["egg_current_no_perception"] = measure("egg", paths, args.repeats, perception=False, actuation="current")
    if args.json:
        print(json.dumps(out, indent=2, default=float))
    else:
        print(f"load average at start: {out['load_average']:.2f} (2 cores)")
        for k, v in out.items():
            if k != "load_average":
                print(report(k, v))
    return 0


if __name__ == "__main__":
    sys.exit(main())
