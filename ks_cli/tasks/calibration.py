"""The open-loop baseline's best fixed squeeze, swept on the calibration seeds.

``--no-tactile`` closes the hand by a fixed squeeze beyond the perceived surface
(``grasp.open_loop_squeeze``, m of aperture). A fair ablation gives it the best such squeeze:
`sweep_open_loop_squeeze` runs the randomised trials of every candidate on the task config's
calibration seeds (``[seeds] calibration``, disjoint from the report seeds) and returns the
success rate of each; the winner (highest success, ties to the smaller squeeze) is what the
shipped config stores. Run it with::

    python -m ks_cli.tasks.calibration egg --squeeze 0.004 0.008 0.012 0.016 --n 20 --workers 2

(``--model`` / ``--classifier`` default to the ``--train`` artifacts of seed `TRAIN_SEED` in ``build/train``,
built when absent). The episodes use the default actuation (current-driven fingers): the
open-loop command is a fixed squeeze target of the joint-space position loop that the motor
currents implement (docs/tasks.md, "Ablation"). It prints one markdown row per candidate
(``k/n`` and the failures by kind) for the sweep table of docs/tasks.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ks_cli.config import HandConfig
from ks_cli.control.synergy import SynergyReference
from ks_cli.sim.task_config import TaskConfig
from ks_cli.tasks.rollout import EpisodeOptions, run_trials

#: Seed of the ``--train`` artifacts (model fit, classifier, motor calibration) of the trial report
#: (`ks_cli.tasks.report`) and of the ketchup sweep. The report was run with seed-5 artifacts (a
#: stale ``build/train`` that was reused without a seed check, since fixed in
#: `ks_cli.commands._train.train_from_sample`); 5 is therefore what reproduces it. The egg and grape
#: sweeps were run with seed-7 artifacts (docs/tasks.md).
TRAIN_SEED = 5


def sweep_open_loop_squeeze(cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, classifier: Any,
                            squeezes: list[float], n: int, *, perception: bool = True,
                            workers: int = 1, actuation: str = "current") -> dict[str, Any]:
    """Success rate of each open-loop squeeze over ``n`` randomised calibration seeds."""
    lo, hi = cfg.seeds.calibration
    n = min(n, hi - lo + 1)
    rows = []
    for s in squeezes:
        opt = EpisodeOptions(tactile=False, perception=perception, randomize=True, open_loop_squeeze=float(s),
                             actuation=actuation)
        out = run_trials(cfg, hand, ref, classifier, n=n, seed=lo, options=opt, workers=workers)
        summ = out["summary"]
        rows.append({"squeeze": float(s), "success_rate": summ["success_rate"], "successes": summ["successes"],
                     "failures": summ["failures"],
                     "grip_force_mean": next((q["mean"] for q in summ["quantities"]
                                              if q["quantity"] == "grip_force_mean"), None)})
        print(f"{cfg.task}: squeeze {s:g} m -> {summ['successes']}/{n} {summ['failures']}", file=sys.stderr, flush=True)
    best = max(rows, key=lambda r: (r["success_rate"], -r["squeeze"]))
    return {"task": cfg.task, "calibration_seeds": [lo, lo + n - 1], "n": n, "rows": rows, "best": best["squeeze"]}


def sweep_table_row(res: dict[str, Any]) -> str:
    """One markdown row: task, then per candidate ``k/n`` (failures by kind), then the winner."""
    cells = []
    for r in res["rows"]:
        fails = ", ".join(f"{v} {k}" for k, v in sorted(r["failures"].items()))
        cells.append(f"{r['squeeze'] * 1000:g} mm: {r['successes']}/{res['n']}" + (f" ({fails})" if fails else ""))
    return f"| {res['task']} | " + " | ".join(cells) + f" | {res['best'] * 1000:g} mm |"


def main(argv: list[str] | None = None) -> int:
    from ks_cli.config import load_hand
    from ks_cli.control.synergy import reference_from_model
    from ks_cli.io.classifier import load_classifier
    from ks_cli.io.synergy_model import load_synergy_model
    from ks_cli.sim.task_config import load_task_config

    ap = argparse.ArgumentParser(description="sweep the open-loop squeeze on the calibration seeds")
    ap.add_argument("task")
    ap.add_argument("--model", default=None, help="model.h5 (default: the --train artifacts in --train-dir)")
    ap.add_argument("--classifier", default=None)
    ap.add_argument("--train-dir", default="build/train")
    ap.add_argument("--squeeze", type=float, nargs="+", default=[0.004, 0.008, 0.012, 0.016])
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--actuation", default="current", choices=["current", "position"])
    a = ap.parse_args(argv)
    cfg = load_task_config(a.task)
    hand = load_hand()
    model, classifier = a.model, a.classifier
    if model is None:
        from pathlib import Path

        from ks_cli.commands._train import train_from_sample

        built = train_from_sample(Path(a.train_dir), hand, TRAIN_SEED, motor=False)
        model, classifier = built["model"], classifier or built["classifier"]
    ref = reference_from_model(load_synergy_model(model), cfg.object.kind)
    clf = load_classifier(classifier) if classifier else None
    res = sweep_open_loop_squeeze(cfg, hand, ref, clf, a.squeeze, a.n, perception=clf is not None,
                                  workers=a.workers, actuation=a.actuation)
    print(sweep_table_row(res), file=sys.stderr)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
