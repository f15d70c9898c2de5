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

The tactile mode gets the same care: `sweep_regulation` runs the touch trials of every
regulation band ``force_min:force_max`` (N of sensed grip, Eq. 11's window) and nominal break
limit prior (``[object] force_limit``, which sets the per-contact back-off at ``safety x`` it)
on the same calibration seeds, with the calibrated force-to-current network in the loop as in
the trial report; the winner (`best_regulation`: highest success, ties to the lighter grip:
the lower ``force_max``, then ``force_min``, then the lower limit prior) is what the config
stores::

    python -m ks_cli.tasks.calibration grape --band 0.3:0.6 0.4:0.8 0.5:1.0 0.8:1.5 --limit 1.7 3.0 --n 40 --workers 2
"""

from __future__ import annotations

import argparse
import dataclasses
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
#: `ks_cli.commands._train.train_from_sample`); 5 is therefore what reproduces it. The egg's squeeze
#: sweep was run with seed-7 artifacts, the grape's squeeze and band sweeps with seed 5 (docs/tasks.md).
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
                                              if q["quantity"] == "grip_force_mean"), None),
                     **_ranges(summ), "failed_seeds": {r.seed: r.failure for r in out["trials"] if not r.success}})
        print(f"{cfg.task}: squeeze {s:g} m -> {summ['successes']}/{n} {summ['failures']}", file=sys.stderr, flush=True)
    best = best_squeeze(rows)
    return {"task": cfg.task, "calibration_seeds": [lo, lo + n - 1], "n": n, "rows": rows, "best": best["squeeze"]}


def best_squeeze(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The open-loop winner: the highest success rate, ties to the smaller squeeze."""
    return max(rows, key=lambda r: (r["success_rate"], -r["squeeze"]))


def best_regulation(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The tactile winner: the highest success rate, ties to the lighter grip (the lower
    ``force_max``, then the lower ``force_min``, then the lower nominal ``force_limit``, which
    backs off earlier)."""
    return max(rows, key=lambda r: (r["success_rate"], -r["force_max"], -r["force_min"], -r["force_limit"]))


def with_regulation(cfg: TaskConfig, force_min: float, force_max: float, force_limit: float) -> TaskConfig:
    """``cfg`` with the regulation band ``[force_min, force_max]`` (N) and the nominal break
    limit prior ``force_limit`` (N per contact) of one sweep candidate."""
    if not 0.0 < force_min <= force_max:
        raise ValueError(f"band {force_min}:{force_max}: need 0 < force_min <= force_max")
    if force_limit <= 0.0:
        raise ValueError(f"force_limit {force_limit}: must be > 0")
    return dataclasses.replace(cfg, grasp=dataclasses.replace(cfg.grasp, force_min=float(force_min),
                                                              force_max=float(force_max)),
                               object=dataclasses.replace(cfg.object, force_limit=float(force_limit)))


def _ranges(summ: dict[str, Any]) -> dict[str, list[float] | None]:
    """Over-trial ranges ``[min, max]`` (N) of the per-trial mean and peak grip and the peak object force."""
    q = {x["quantity"]: x for x in summ["quantities"]}
    return {f"{k}_range": [q[k]["min"], q[k]["max"]] if k in q else None
            for k in ("grip_force_mean", "grip_force_peak", "peak_object_force")}


def sweep_regulation(cfg: TaskConfig, hand: HandConfig, ref: SynergyReference, classifier: Any,
                     bands: list[tuple[float, float]], limits: list[float], n: int, *, perception: bool = True,
                     workers: int = 1, actuation: str = "current", motor_network: Any = None) -> dict[str, Any]:
    """Success rate of each regulation band x nominal break limit over ``n`` randomised calibration
    seeds, with touch (the true break limits are drawn from the catalogue, whatever the prior)."""
    lo, hi = cfg.seeds.calibration
    n = min(n, hi - lo + 1)
    rows = []
    for fmin, fmax in bands:
        for lim in limits:
            c = with_regulation(cfg, fmin, fmax, lim)
            opt = EpisodeOptions(tactile=True, perception=perception, randomize=True, actuation=actuation,
                                 motor_network=motor_network)
            out = run_trials(c, hand, ref, classifier, n=n, seed=lo, options=opt, workers=workers)
            summ = out["summary"]
            rows.append({"force_min": float(fmin), "force_max": float(fmax), "force_limit": float(lim),
                         "success_rate": summ["success_rate"], "successes": summ["successes"],
                         "failures": summ["failures"], **_ranges(summ),
                         "failed_seeds": {r.seed: r.failure for r in out["trials"] if not r.success}})
            print(f"{cfg.task}: band {fmin:g}:{fmax:g} N, limit {lim:g} N -> {summ['successes']}/{n} "
                  f"{summ['failures']}", file=sys.stderr, flush=True)
    best = best_regulation(rows)
    return {"task": cfg.task, "calibration_seeds": [lo, lo + n - 1], "n": n, "rows": rows,
            "best": {"force_min": best["force_min"], "force_max": best["force_max"], "force_limit": best["force_limit"]}}


def regulation_table_rows(res: dict[str, Any]) -> list[str]:
    """Markdown rows: band, limit prior, ``k/n`` (failures by kind), grip means and peaks (N)."""
    def rng(r: dict[str, Any], key: str) -> str:
        v = r[key]
        return "-" if v is None else f"{v[0]:.2f}-{v[1]:.2f}"
    out = []
    for r in res["rows"]:
        fails = ", ".join(f"{v} {k}" for k, v in sorted(r["failures"].items()))
        win = all(r[k] == res["best"][k] for k in ("force_min", "force_max", "force_limit"))
        out.append(f"| {res['task']} | {r['force_min']:g}-{r['force_max']:g} | {r['force_limit']:g} | "
                   f"{r['successes']}/{res['n']}" + (f" ({fails})" if fails else "") +
                   f" | {rng(r, 'grip_force_mean_range')} | {rng(r, 'grip_force_peak_range')} | "
                   f"{rng(r, 'peak_object_force_range')} | {'stored' if win else ''} |")
    return out


def _band(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"band {text!r}: expected FMIN:FMAX in N, e.g. 0.5:1.0") from None
    if not 0.0 < lo <= hi:
        raise argparse.ArgumentTypeError(f"band {text!r}: need 0 < FMIN <= FMAX")
    return lo, hi


def sweep_table_row(res: dict[str, Any]) -> str:
    """One markdown row: task, then per candidate ``k/n`` (failures by kind), then the winner."""
    cells = []
    for r in res["rows"]:
        fails = ", ".join(f"{v} {k}" for k, v in sorted(r["failures"].items()))
        grip = r.get("grip_force_mean_range")
        cells.append(f"{r['squeeze'] * 1000:g} mm: {r['successes']}/{res['n']}" + (f" ({fails})" if fails else "")
                     + ("" if grip is None else f", grip {grip[0]:.2f}-{grip[1]:.2f} N"))
    return f"| {res['task']} | " + " | ".join(cells) + f" | {res['best'] * 1000:g} mm |"


def main(argv: list[str] | None = None) -> int:
    from ks_cli.config import load_hand
    from ks_cli.control.synergy import reference_from_model
    from ks_cli.io.classifier import load_classifier
    from ks_cli.io.synergy_model import load_synergy_model
    from ks_cli.sim.task_config import load_task_config

    ap = argparse.ArgumentParser(description="sweep the open-loop squeeze (default) or, with --band, the tactile "
                                             "regulation band and break-limit prior on the calibration seeds")
    ap.add_argument("task")
    ap.add_argument("--model", default=None, help="model.h5 (default: the --train artifacts in --train-dir)")
    ap.add_argument("--classifier", default=None)
    ap.add_argument("--motor-model", default=None, help="motor.h5 for --band (default: the --train artifacts)")
    ap.add_argument("--train-dir", default="build/train")
    ap.add_argument("--squeeze", type=float, nargs="+", default=[0.004, 0.008, 0.012, 0.016])
    ap.add_argument("--band", type=_band, nargs="+", default=None,
                    help="touch: regulation bands FMIN:FMAX (N of sensed grip) to sweep instead of the squeeze")
    ap.add_argument("--limit", type=float, nargs="+", default=None,
                    help="with --band: nominal break-limit priors (N per contact; default: the config's)")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--actuation", default="current", choices=["current", "position"])
    a = ap.parse_args(argv)
    cfg = load_task_config(a.task)
    hand = load_hand()
    model, classifier, motor = a.model, a.classifier, a.motor_model
    if model is None or (a.band and motor is None):
        from pathlib import Path

        from ks_cli.commands._train import train_from_sample

        built = train_from_sample(Path(a.train_dir), hand, TRAIN_SEED, motor=bool(a.band))
        model, classifier = model or built["model"], classifier or built["classifier"]
        motor = motor or built.get("motor")
    ref = reference_from_model(load_synergy_model(model), cfg.object.kind)
    clf = load_classifier(classifier) if classifier else None
    if a.band:
        from ks_cli.io.motor_model import load_motor_model

        net = load_motor_model(motor, hand)[0] if motor else None
        limits = a.limit or [cfg.object.force_limit]
        res = sweep_regulation(cfg, hand, ref, clf, a.band, limits, a.n, perception=clf is not None,
                               workers=a.workers, actuation=a.actuation, motor_network=net)
        print("\n".join(regulation_table_rows(res)), file=sys.stderr)
    else:
        res = sweep_open_loop_squeeze(cfg, hand, ref, clf, a.squeeze, a.n, perception=clf is not None,
                                      workers=a.workers, actuation=a.actuation)
        print(sweep_table_row(res), file=sys.stderr)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
