"""Task benchmark: real-time factor of one egg episode (with and without the camera + perception
step), the controller's step time, and (``--trials N``) success rates with and without tactile
regulation over N randomised episodes.

The real-time factor is simulated seconds per wall second of the whole episode (model build,
settle, perception, planning, control). The control-step time is the episode's wall time minus
perception and minus the physics alone (the same number of ``mj_step`` calls replayed on the
model), divided by the number of control steps; the physics cost per step is printed beside it
as the baseline measured in the same run. Target: >= 5x real time.

    python benchmarks/bench_task.py                 # RTF + control step (egg)
    python benchmarks/bench_task.py --quick         # smoke test (fewer training scenes)
    python benchmarks/bench_task.py --trials 100    # + success rate with / without tactile
    python benchmarks/bench_task.py --trials 100 --task ketchup --workers 2
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ks_cli.cli import main as ks_main  # noqa: E402
from ks_cli.config import load_hand  # noqa: E402
from ks_cli.io.classifier import load_classifier  # noqa: E402
from ks_cli.io.synergy_model import load_synergy_model  # noqa: E402
from ks_cli.sim.runner import Episode, EpisodeOptions, reference_from_model, run_trials  # noqa: E402
from ks_cli.sim.task_config import load_task_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _quiet(argv: list[str]) -> None:
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = ks_main(argv)
    if code != 0:
        raise SystemExit(f"ks {' '.join(argv)} failed with exit code {code}")


def build_inputs(folder: Path, scenes: int) -> tuple[Path, Path]:
    demos, model = folder / "demos.h5", folder / "model.h5"
    sc, clf = folder / "scenes.h5", folder / "classifier.h5"
    if not model.exists():
        _quiet(["ingest", str(REPO / "sample_data" / "demos" / "csv"), "--out", str(demos), "--force"])
        _quiet(["fit", str(demos), "--out", str(model), "--force"])
    if not clf.exists():
        _quiet(["simulate-scenes", "--n", str(scenes), "--seed", "1", "--out", str(sc), "--force"])
        _quiet(["train-svm", str(sc), "--out", str(clf), "--force"])
    return model, clf


def physics_baseline(ep: Episode, n_steps: int) -> float:
    """Seconds per mj_step on the episode's model (replayed from the initial state)."""
    import mujoco

    d = mujoco.MjData(ep.model)
    ep.h.set_arm_q(d, ep.q_home)
    mujoco.mj_forward(ep.model, d)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(ep.model, d)
    return (time.perf_counter() - t0) / n_steps


def episode_timing(task: str, model, clf, perception: bool, repeats: int) -> dict:
    hand = load_hand()
    cfg = load_task_config(task)
    ref = reference_from_model(model, cfg.object.kind)
    best = None
    for r in range(repeats):
        ep = Episode(cfg, hand, ref, clf if perception else None,
                     EpisodeOptions(perception=perception, seed=r, log_rate=100.0))
        res = ep.run()
        if best is None or res.wall_time < best[1].wall_time:
            best = (ep, res)
    ep, res = best
    n_phys = int(round(res.sim_time / cfg.sim.timestep))
    t_phys = physics_baseline(ep, min(n_phys, 4000))
    steps = max(int(res.metrics.get("control_steps", 1)), 1)
    t_perc = float(res.metrics.get("perception_time", 0.0))
    control = (res.wall_time - t_perc - t_phys * n_phys) / steps
    return {"success": res.success, "reason": res.reason, "sim_time_s": res.sim_time, "wall_time_s": res.wall_time,
            "real_time_factor": res.real_time_factor, "perception_time_s": t_perc, "physics_step_us": t_phys * 1e6,
            "physics_only_rtf": cfg.sim.timestep / t_phys, "control_step_us": control * 1e6,
            "control_steps": steps, "grip_force_mean": res.metrics.get("grip_force_mean")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke mode: 20 training scenes, one repeat")
    ap.add_argument("--trials", type=int, default=0, help="also run N randomised trials with and without tactile")
    ap.add_argument("--task", default="egg", help="task of the --trials mode (egg, ketchup, grape)")
    ap.add_argument("--workers", type=int, default=2, help="joblib workers of the --trials mode")
    ap.add_argument("--work", type=Path, default=None, help="folder for model.h5 / classifier.h5 (reused)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    tmp = None
    work = args.work
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench_task_")
        work = Path(tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    model_p, clf_p = build_inputs(work, 20 if args.quick else 40)
    model, clf = load_synergy_model(model_p), load_classifier(clf_p)
    repeats = 1 if args.quick else 2
    out: dict = {"task_timing": "egg"}
    out["without_perception"] = episode_timing("egg", model, clf, False, repeats)
    out["with_perception"] = episode_timing("egg", model, clf, True, repeats)
    if args.trials > 0:
        hand = load_hand()
        cfg = load_task_config(args.task)
        ref = reference_from_model(model, cfg.object.kind)
        for name, tactile in (("tactile", True), ("no_tactile", False)):
            t0 = time.perf_counter()
            r = run_trials(cfg, hand, ref, clf, n=args.trials, seed=1000, tactile=tactile, randomize=True,
                           workers=args.workers)
            s = r["summary"]
            s["wall_time_s"] = time.perf_counter() - t0
            out[f"trials_{args.task}_{name}"] = s
    if args.json:
        print(json.dumps(out, indent=2, default=float))
    else:
        for key in ("without_perception", "with_perception"):
            v = out[key]
            print(f"egg episode {key.replace('_', ' ')}: {v['sim_time_s']:.1f} s simulated in {v['wall_time_s']:.2f} s "
                  f"-> real-time factor {v['real_time_factor']:.2f}x (target >= 5x); perception {v['perception_time_s']:.2f} s; "
                  f"physics {v['physics_step_us']:.0f} us/step (physics alone {v['physics_only_rtf']:.1f}x real time); "
                  f"controller {v['control_step_us']:.0f} us per {1e3 * load_task_config('egg').sim.timestep * 2:.0f} ms "
                  f"control step; success {v['success']}")
        for k, v in out.items():
            if k.startswith("trials_"):
                print(f"{k}: success {v['successes']}/{v['n_trials']} = {v['success_rate']:.3f} "
                      f"(95 % Wilson {v['ci95_low']:.3f}-{v['ci95_high']:.3f}); failures {v['failures']}; "
                      f"grip force mean {v.get('grip_force_mean_mean', float('nan')):.2f} N "
                      f"[{v.get('grip_force_mean_min', float('nan')):.2f}, {v.get('grip_force_mean_max', float('nan')):.2f}]; "
                      f"{v['wall_time_s']:.0f} s")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
