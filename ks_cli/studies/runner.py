"""`run_study`: a study file's tasks x arms x conditions x seeds as units on one `UnitPool`.

The runner plans the cells of the study (`plan_cells`), builds or reuses the ``--train``
artifacts of the study's training seed (`ks_cli.studies.training.train_from_sample`), and runs
one unit per trial (`ks_cli.studies.units.run_unit`) in at most two phases:

1. **calibration** (on the calibration seeds): every cell of a calibration study
   (``split = "calibration"``), whose rule then names the winner per (task, condition, severity);
   or, in a report study whose fixed grip is ``squeeze = "best"``, the candidate squeezes, whose
   winner (`best_squeeze`) is the fixed grip of the report phase;
2. **report** (on the report seeds): the cells of a report study.

Each phase is one ``pool.map`` with its own checkpoint (``<out>.calibration.ckpt`` and
``<out>.ckpt``), so an interrupted study resumes in either phase; the units' results do not
depend on where they ran. `StudyResult` holds the records, the cell summaries, the winners and
the options that identify each cell (`ks_cli.studies.regression`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ks_cli.studies.cells import RULES, CellKey, cell_summary, winners
from ks_cli.studies.least_grip import annotate_least_grip
from ks_cli.studies.regression import cell_options, config_fingerprint, trial_record
from ks_cli.studies.spec import StudySpec, load_configs
from ks_cli.studies.units import StudyRecord, Unit, load_record, run_unit, save_record


@dataclass
class StudyResult:
    """The outcome of a study: records in unit order, cells (summaries) in plan order, the winners."""

    spec: StudySpec
    records: list[StudyRecord]
    keys: list[CellKey]
    cells: list[dict[str, Any]]
    winners: list[dict[str, Any]]
    options: dict[CellKey, dict[str, Any]]
    versions: dict[str, Any]
    inputs: list[dict[str, Any]]
    checkpoints: list[Path] = field(default_factory=list)

    def cell_groups(self) -> list[tuple[dict[str, Any], CellKey, list[StudyRecord]]]:
        """(summary, key, records) per cell, in plan order."""
        by: dict[CellKey, list[StudyRecord]] = {}
        for r in self.records:
            by.setdefault(r.cell, []).append(r)
        return [(s, k, by.get(k, [])) for s, k in zip(self.cells, self.keys)]

    def summary(self, out: str | None = None, figure: str | None = None) -> dict[str, Any]:
        """What ``ks study --json`` prints (docs/studies.md)."""
        s = self.spec
        return {"study": s.name, "description": s.description, "split": s.split, "out": out, "figure": figure,
                "n_trials": len(self.records), "seeds": {"report": s.report_seeds, "calibration": s.calibration_seeds},
                "train_seed": s.train_seed, "versions": self.versions, "cells": self.cells, "winners": self.winners}


def _touch_keys(spec: StudySpec, cfg: Any, task: str, cond: str, sev: float | None, split: str) -> list[CellKey]:
    if spec.touch is None:
        return []
    bands = spec.touch.bands or ((cfg.grasp.force_min, cfg.grasp.force_max),)
    limits = spec.touch.force_limits or (cfg.object.force_limit,)
    regs: tuple[str | None, ...] = spec.touch.regulations or (None,)
    # the slip-aware regulator has no band (ks_cli.control.slip): one cell per break-limit prior, with the
    # config's band as its identity, however many bands the band regulator sweeps
    own = ((cfg.grasp.force_min, cfg.grasp.force_max),)
    return [CellKey(task, cond, sev, "touch", split, force_min=b[0], force_max=b[1], force_limit=lim, regulation=r)
            for r in regs for b in (own if (r or cfg.grasp.regulation) == "slip" else bands) for lim in limits]


def plan_cells(spec: StudySpec, configs: dict[str, Any], phase: str,
               best: dict[tuple[Any, ...], float] | None = None) -> list[CellKey]:
    """The cells of one phase (module docstring); ``best``: the calibrated squeeze (m) per (task,
    condition, severity) for a report study's ``squeeze = "best"``."""
    keys: list[CellKey] = []
    for task in spec.tasks:
        cfg = configs[task]
        for cond, levels in spec.conditions:
            for sev in levels:
                fixed = spec.fixed
                grid = () if fixed is None else tuple(v / 1000.0 for v in fixed.squeeze_mm.get(task, ()))
                if phase == "calibration" and spec.split == "calibration":
                    keys += _touch_keys(spec, cfg, task, cond, sev, "calibration")
                    keys += [CellKey(task, cond, sev, "fixed", "calibration", squeeze_m=s) for s in grid]
                elif phase == "calibration":
                    if fixed is not None and fixed.squeeze == "best":
                        keys += [CellKey(task, cond, sev, "fixed", "calibration", squeeze_m=s) for s in grid]
                elif spec.split == "report":
                    keys += _touch_keys(spec, cfg, task, cond, sev, "report")
                    if fixed is None:
                        continue
                    if fixed.squeeze == "stored":
                        squeezes: tuple[float | None, ...] = (cfg.grasp.open_loop_squeeze,)
                    elif fixed.squeeze == "grid":
                        squeezes = grid
                    else:
                        squeezes = (None if best is None else best[(task, cond, sev)],)
                    keys += [CellKey(task, cond, sev, "fixed", "report", squeeze_m=s) for s in squeezes]
    return keys


def phase_checkpoint(checkpoint: Path | None, phase: str, phases: int) -> Path | None:
    """The checkpoint folder of a phase: ``<out>.ckpt`` for the last phase, ``<out>.calibration.ckpt`` for
    the calibration phase of a two-phase study."""
    if checkpoint is None or phases == 1 or phase == "report":
        return checkpoint
    return checkpoint.with_name(checkpoint.name.replace(".ckpt", f".{phase}.ckpt"))


def code_versions() -> dict[str, Any]:
    """The versions a study ran on: ks (and its git commit, ``+dirty`` with local changes), mujoco, numpy, python."""
    import platform
    import subprocess

    import mujoco
    import numpy

    from ks_cli import __version__

    git = None
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode == 0:
            dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=30)
            git = head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        git = None
    return {"ks": __version__, "git": git, "mujoco": mujoco.__version__, "numpy": numpy.__version__,
            "python": platform.python_version()}


def study_inputs(spec: StudySpec, hand: Any, train_dir: Path, say: Callable[[str], None] | None = None
                 ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Train (or reuse) and load what the study's episodes need: ``(shared, inputs)``, the unit function's
    shared arguments (configs, synergy references, classifier, network, hand, episode settings) and the
    input records (study file, task configs, ``--train`` artifacts with their sha256)."""
    from ks_cli.artifacts import input_record
    from ks_cli.control.synergy import check_reference, reference_from_model
    from ks_cli.io.synergy_model import load_synergy_model
    from ks_cli.studies.training import TRAIN_SYNERGIES, train_from_sample

    configs = load_configs(spec)
    ep = spec.episode
    refs: dict[str, Any] = {}
    built: dict[str, Path] = {}
    for task, cfg in configs.items():
        paths = train_from_sample(train_dir, hand, spec.train_seed, TRAIN_SYNERGIES.get(task),
                                  classifier=ep.perception, motor=ep.motor_network, say=say)
        built.update({k: v for k, v in paths.items() if k != "demos"})
        ref = reference_from_model(load_synergy_model(paths["model"]), cfg.object.kind, str(paths["model"]))
        check_reference(ref, hand.joints, str(paths["model"]))
        refs[task] = ref
    classifier = network = None
    if ep.perception:
        from ks_cli.io.classifier import load_classifier

        classifier = load_classifier(built["classifier"])
    networks: dict[tuple[float, int], Any] = {}
    if ep.motor_network:
        from ks_cli.io.motor_model import load_motor_model
        from ks_cli.studies.conditions import mismatch_sets
        from ks_cli.studies.training import train_mismatched_motors

        network = load_motor_model(built["motor"], hand)[0]
        # motor_mismatch: one network per motor set, calibrated on presses of that set's motors
        mism = train_mismatched_motors(train_dir, hand, spec.train_seed, mismatch_sets(spec.conditions, hand), say)
        networks = {key: load_motor_model(p, hand)[0] for key, p in mism.items()}
        built.update({f"motor_mismatch_{lv:g}_{k}": p for (lv, k), p in mism.items()})
    inputs = [input_record(spec.source)] + [input_record(cfg.source) for cfg in configs.values()] + \
        [input_record(p) for p in dict.fromkeys(built.values())]
    shared = {"hand": hand, "configs": configs, "refs": refs, "classifier": classifier, "network": network,
              "episode": ep, "networks": networks or None}
    return shared, inputs


def _successes(rows: list[StudyRecord]) -> str:
    return f"{sum(1 for r in rows if r.success)} succeeded"


def run_study(spec: StudySpec, *, hand: Any, pool: Any, train_dir: Path,
              say: Callable[[str], None] | None = None) -> StudyResult:
    """Run a study (module docstring) on ``pool`` (a `ks_cli.parallel.UnitPool`, its checkpoint beside the
    output); ``say`` gets one line per training step and phase."""
    from ks_cli.parallel import Codec

    shared, inputs = study_inputs(spec, hand, train_dir, say)
    configs = shared["configs"]
    versions = code_versions()
    # the code's versions too: a checkpoint of another commit (or other library versions) is not resumed into
    # a study that would then mix trials of two programs
    base = {"stage": "study", "study": spec.to_dict(), "inputs": inputs, "versions": versions,
            "configs": {t: config_fingerprint(c, hand) for t, c in configs.items()}}
    two = spec.split == "report" and spec.fixed is not None and spec.fixed.squeeze == "best"
    phases = (["calibration"] if spec.split == "calibration" else []) + (["calibration", "report"] if two else []) + \
        (["report"] if spec.split == "report" and not two else [])
    records: list[StudyRecord] = []
    keys: list[CellKey] = []
    best: dict[tuple[Any, ...], float] = {}
    won: list[dict[str, Any]] = []
    used: list[Path] = []
    for phase in phases:
        phase_keys = plan_cells(spec, configs, phase, best if phase == "report" else None)
        lo, hi = spec.calibration_seeds if phase == "calibration" else spec.report_seeds  # type: ignore[misc]
        units = [Unit(k, i, s) for k in phase_keys for i, s in enumerate(range(lo, hi + 1))]
        ckpt = phase_checkpoint(pool.checkpoint, phase, len(phases))
        if ckpt is not None:
            used.append(ckpt)
        if say is not None:
            say(f"{spec.name}: {phase} phase, {len(phase_keys)} cells x {hi - lo + 1} seeds ({lo}-{hi}) = "
                f"{len(units)} trials")
        p = dataclasses.replace(pool, checkpoint=ckpt, description=f"{spec.name} {phase}")
        fingerprint = {**base, "phase": phase, "cells": [dataclasses.asdict(k) for k in phase_keys]}
        rows = p.map(run_unit, units, shared=shared, fingerprint=fingerprint,
                     codec=Codec(save=save_record, load=load_record), note=_successes)
        records += rows
        keys += phase_keys
        if phase == "calibration":
            cal_cells = _summaries(phase_keys, rows)
            rule = RULES[spec.rule] if spec.rule is not None else (RULES["best_squeeze"] if two else None)
            won = winners(rule, cal_cells) if rule is not None else []
            best = {(w["task"], w["condition"], w["severity"]): _squeeze_of(w, phase_keys) for w in won
                    if w["arm"] == "fixed"}
    cells = _summaries(keys, records)
    options = {k: cell_options(spec, k, c["seeds"], configs[k.task], hand) for k, c in zip(keys, cells)}
    return StudyResult(spec=spec, records=records, keys=keys, cells=cells, winners=won, options=options,
                       versions=versions, inputs=inputs, checkpoints=used)


def _squeeze_of(winner: dict[str, Any], keys: list[CellKey]) -> float:
    """The exact squeeze (m) of a winning cell (its ``squeeze_mm`` is rounded)."""
    return next(k.squeeze_m for k in keys if k.arm == "fixed" and k.public()["squeeze_mm"] == winner["squeeze_mm"]
                and k.setting() == (winner["task"], winner["condition"], winner["severity"]))  # type: ignore[return-value]


def _summaries(keys: list[CellKey], records: list[StudyRecord]) -> list[dict[str, Any]]:
    """The cells' summaries, with the least-grip ladder's fields where the study runs one
    (`ks_cli.studies.least_grip`)."""
    by: dict[CellKey, list[StudyRecord]] = {}
    for r in records:
        by.setdefault(r.cell, []).append(r)
    cells = [cell_summary(k, by.get(k, [])) for k in keys]
    return annotate_least_grip(cells, [[trial_record(r) for r in by.get(k, [])] for k in keys])


def write_result(path: Path, result: StudyResult, *, force: bool = False) -> Path:
    """Write the ``study`` artifact of a finished study (`ks_cli.io.study`)."""
    from ks_cli.io.study import write_study
    from ks_cli.studies.units import record_columns

    s = result.spec
    trials, metrics = record_columns(result.records)
    attrs = {"name": s.name, "description": s.description, "split": s.split, "study_toml": s.text,
             "versions": result.versions, "n_trials": len(result.records), "cells": result.cells,
             "winners": result.winners}
    seed = {"train": s.train_seed, "report": s.report_seeds, "calibration": s.calibration_seeds}
    return write_study(path, trials=trials, metrics=metrics, attrs=attrs, config=s.to_dict(), inputs=result.inputs,
                       seed=seed, force=force)


__all__ = ["StudyResult", "code_versions", "phase_checkpoint", "plan_cells", "run_study", "study_inputs",
           "write_result"]
