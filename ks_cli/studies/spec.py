"""A study file (TOML) -> a validated, frozen `StudySpec`; the shipped studies.

The format (every key, unit and default) is described once, in docs/studies.md. Unknown sections
and keys are refused, empty grids too, and so are report seeds that overlap the calibration
seeds (the study's, or the ones the task configs were tuned on), a condition level outside its
cited range and a condition a task cannot express: each a `KsError` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ks_cli.config import load_toml
from ks_cli.errors import KsError
from ks_cli.resources import data_path
from ks_cli.studies.conditions import condition_label, get_condition
from ks_cli.studies.study_table import StudyTable as _Table

TOP_KEYS = ("description", "tasks", "split", "rule", "table", "configs", "seeds", "training", "episode", "arms",
            "conditions")
SPLITS = ("report", "calibration")
SQUEEZE_MODES = ("stored", "best", "grid")
ACTUATIONS = ("current", "position")
REGULATIONS = ("band", "slip")   # [arms.touch] regulation: ks_cli.control.grasp (the paper's band) | ks_cli.control.slip


@dataclass(frozen=True)
class EpisodeSettings:
    """``[episode]``: what every trial of the study runs with."""

    perception: bool = True      # camera + perception pipeline (False: the ground-truth oracle, labelled)
    actuation: str = "current"   # current-driven fingers (the paper's) or "position" servos
    motor_network: bool = True   # the calibrated force-to-current network in the loop (current actuation)
    kernel: str = "cauchy"       # KMP kernel of the synergy reference


@dataclass(frozen=True)
class TouchArm:
    """``[arms.touch]``: tactile regulation; optional grids of the regulator, its band and the break-limit prior."""

    bands: tuple[tuple[float, float], ...] | None = None   # N, [force_min, force_max]; None: the config's
    force_limits: tuple[float, ...] | None = None          # N per contact; None: the config's
    regulations: tuple[str, ...] | None = None             # "band" | "slip" ([grasp] regulation); None: the config's


@dataclass(frozen=True)
class FixedArm:
    """``[arms.fixed]``: the open loop at a fixed squeeze (``stored``: the config's; ``best``: the winner of
    ``squeeze_mm`` on the calibration seeds; ``grid``: one cell per ``squeeze_mm``)."""

    squeeze: str = "stored"
    squeeze_mm: dict[str, tuple[float, ...]] = field(default_factory=dict)   # task -> mm


@dataclass(frozen=True)
class StudySpec:
    """A validated study file (docs/studies.md)."""

    name: str
    description: str
    source: str
    text: str
    tasks: tuple[str, ...]
    split: str
    rule: str | None
    table: str | None
    report_seeds: tuple[int, int] | None
    calibration_seeds: tuple[int, int] | None
    train_seed: int
    episode: EpisodeSettings
    touch: TouchArm | None
    fixed: FixedArm | None
    conditions: tuple[tuple[str, tuple[float | None, ...]], ...]
    configs: dict[str, str] = field(default_factory=dict)   # task -> config TOML (absent: the shipped one)

    @property
    def seeds(self) -> tuple[int, int]:
        """The seeds of the study's own cells (its split)."""
        s = self.report_seeds if self.split == "report" else self.calibration_seeds
        assert s is not None
        return s

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (the artifact's ``config``, the checkpoint's fingerprint)."""
        d = dataclasses.asdict(self)
        d.pop("text")
        return d

    def with_trials(self, n: int) -> StudySpec:
        """The first ``n`` seeds of each range (``--trials N``), checked again for overlaps."""
        if n < 1:
            raise KsError(f"--trials must be >= 1, got {n}")
        def first(seeds: tuple[int, int] | None) -> tuple[int, int] | None:
            return None if seeds is None else (seeds[0], seeds[0] + n - 1)

        spec = dataclasses.replace(self, report_seeds=first(self.report_seeds),
                                   calibration_seeds=first(self.calibration_seeds))
        _check_seeds(spec, "--trials")
        return spec

    def with_tasks(self, tasks: list[str]) -> StudySpec:
        """Only ``tasks`` of the study (``--tasks``)."""
        bad = [t for t in tasks if t not in self.tasks]
        if bad or not tasks:
            raise KsError(f"--tasks: {bad or 'none given'} not among the study's tasks {', '.join(self.tasks)}",
                          self.source)
        keep = tuple(t for t in self.tasks if t in tasks)
        fixed = None if self.fixed is None else dataclasses.replace(
            self.fixed, squeeze_mm={t: v for t, v in self.fixed.squeeze_mm.items() if t in keep})
        return dataclasses.replace(self, tasks=keep, fixed=fixed,
                                   configs={t: p for t, p in self.configs.items() if t in keep})


def _tasks(top: _Table) -> tuple[str, ...]:
    from ks_cli.tasks.task_config import TASKS

    v = top.get("tasks")
    if v is None:
        raise top.bad("tasks", f"is missing: list the tasks to run (some of {', '.join(TASKS)})")
    if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
        raise top.bad("tasks", f"must be a non-empty list of task names, got {v!r}")
    bad = [x for x in v if x not in TASKS]
    if bad or len(set(v)) != len(v):
        raise top.bad("tasks", f"has unknown or repeated tasks {bad or v} (expected some of {', '.join(TASKS)})")
    return tuple(v)


def _touch(t: _Table) -> TouchArm:
    bands = None
    if t.has("band_n"):
        raw = t.get("band_n")
        if not isinstance(raw, list) or not raw:
            raise t.bad("band_n", "is an empty grid; give [force_min, force_max] pairs in N")
        out = []
        for b in raw:
            if (not isinstance(b, list) or len(b) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                                   for x in b) or not 0 < b[0] <= b[1]):
                raise t.bad("band_n", f"entries must be [force_min, force_max] in N with 0 < min <= max, got {b!r}")
            out.append((float(b[0]), float(b[1])))
        bands = tuple(out)
    limits = t.numbers("force_limit_n", positive=True) if t.has("force_limit_n") else None
    regs = None
    if t.has("regulation"):   # one regulator, or a list of them (one cell each)
        raw = t.get("regulation")
        raw = [raw] if isinstance(raw, str) else raw
        if (not isinstance(raw, list) or not raw or len(set(map(str, raw))) != len(raw)
                or any(r not in REGULATIONS for r in raw)):
            raise t.bad("regulation", f"must be one of {', '.join(REGULATIONS)} or a list of them without repeats, "
                                      f"got {t.table['regulation']!r}")
        regs = tuple(raw)
    t.done()
    return TouchArm(bands=bands, force_limits=limits, regulations=regs)


def _fixed(t: _Table, tasks: tuple[str, ...]) -> FixedArm:
    mode = t.string("squeeze", SQUEEZE_MODES, default="stored")
    grid: dict[str, tuple[float, ...]] = {}
    if t.has("squeeze_mm"):
        if mode == "stored":
            raise t.bad("squeeze_mm", 'is not used with squeeze = "stored" (the config\'s open_loop_squeeze)')
        raw = t.get("squeeze_mm")
        if isinstance(raw, dict):
            if sorted(raw) != sorted(tasks):
                raise t.bad("squeeze_mm", f"per task must name exactly the study's tasks {list(tasks)}, got "
                                          f"{sorted(raw)}")
            grid = {k: t.numbers(f"squeeze_mm.{k}", raw[k]) for k in tasks}
        else:
            vals = t.numbers("squeeze_mm", raw)
            grid = {k: vals for k in tasks}
        for k, vals in grid.items():
            if any(v < 0 for v in vals):
                raise t.bad("squeeze_mm", f"must be >= 0 mm, got {list(vals)} for {k}")
    elif mode != "stored":
        raise t.bad("squeeze_mm", f'is missing: squeeze = "{mode}" needs the squeezes (mm), a list or a table per task')
    t.done()
    return FixedArm(squeeze=mode, squeeze_mm=grid)


def _conditions(raw: Any, tasks: tuple[str, ...], path: str) -> tuple[tuple[str, tuple[float | None, ...]], ...]:
    top = _Table(raw, "[conditions]", path)
    if not raw:
        raise KsError('[conditions] is empty; name at least one condition, e.g. [conditions.nominal]', path)
    out = []
    for name in raw:
        where = f"[conditions.{name}]"
        cond = get_condition(name, "[conditions]", path)
        t = _Table(top.get(name), where, path)
        levels = t.get("levels")
        if levels is not None and (not isinstance(levels, list) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in levels)):
            raise t.bad("levels", f"must be a list of numbers, got {levels!r}")
        lv = cond.check_levels(levels, f"{where} 'levels'", path)
        companions = _companions(t, name, tasks, path) if t.has("with") else {}
        t.done()
        for task in tasks:
            cond.check_task(task, "[conditions]", path)
        out.append((condition_label(name, companions), lv))
    return tuple(out)


def _companions(t: _Table, name: str, tasks: tuple[str, ...], path: str) -> dict[str, float]:
    """``[conditions.NAME] with = {OTHER = level}``: fixed companion conditions, each in its own cited range."""
    raw = t.get("with")
    if not isinstance(raw, dict) or not raw:
        raise t.bad("with", f"must be a table of companion conditions and their levels, e.g. {{slippery = 0.2}}, "
                            f"got {raw!r}")
    out = {}
    for other, v in raw.items():
        key = f"{t.where} 'with.{other}'"
        if other == name:
            raise KsError(f"{key}: a condition cannot be its own companion", path)
        cond = get_condition(other, f"{t.where} 'with'", path)
        if cond.parameter is None:
            raise KsError(f"{key}: condition '{other}' has no parameter, so it cannot be a companion", path)
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            raise KsError(f"{key} must be one number in {cond.range_text()}, got {v!r}", path)
        out[other] = cond.check_levels([float(v)], key, path)[0]
        for task in tasks:
            cond.check_task(task, f"{t.where} 'with'", path)
    return out  # type: ignore[return-value]


def _check_seeds(spec: StudySpec, where: str = "") -> None:
    """Report seeds disjoint from the study's calibration seeds and from the task configs' (constants were
    tuned on those); the seeds each split needs are present. ``where``: the option that changed them."""
    path = spec.source
    where = f"{where}: [seeds]" if where else "[seeds]"
    rep, cal = spec.report_seeds, spec.calibration_seeds
    if spec.split == "report" and rep is None:
        raise KsError(f"{where} 'report' is missing: the study's cells run on the report seeds", path)
    if spec.split == "calibration" and cal is None:
        raise KsError(f"{where} 'calibration' is missing: a calibration study's cells run on them", path)
    if spec.fixed is not None and spec.fixed.squeeze == "best" and cal is None:
        raise KsError(f'{where} \'calibration\' is missing: squeeze = "best" is chosen on them', path)
    if rep is not None and cal is not None and not (rep[1] < cal[0] or rep[0] > cal[1]):
        raise KsError(f"{where} 'report' {rep[0]}-{rep[1]} overlaps 'calibration' {cal[0]}-{cal[1]}; "
                      "report on seeds the constants were not tuned on", path)
    if rep is not None:
        for task, cfg in load_configs(spec).items():
            if cfg.seeds.overlaps(*rep):
                lo, hi = cfg.seeds.calibration
                raise KsError(f"{where} 'report' {rep[0]}-{rep[1]} overlaps the calibration seeds {lo}-{hi} "
                              f"of the {task} config {cfg.source} (its constants were tuned on them)", path)


def load_configs(spec: StudySpec) -> dict[str, Any]:
    """The task configs of the study (``configs`` or the shipped ones), by task."""
    from ks_cli.tasks.task_config import load_task_config

    return {t: load_task_config(t, spec.configs.get(t)) for t in spec.tasks}


def parse_study(raw: dict[str, Any], path: str, text: str = "") -> StudySpec:
    """Validate a parsed study file (module docstring); `KsError` naming ``path`` and the key."""
    from ks_cli.control.synergy import TASK_KERNELS
    from ks_cli.studies.cells import RULES
    from ks_cli.studies.tables import TABLES

    top = _Table(raw, "", path)
    extra = sorted(set(raw) - set(TOP_KEYS))
    if extra:
        raise KsError(f"unknown keys or sections {extra} (expected some of {', '.join(TOP_KEYS)})", path)
    desc = top.get("description")
    if not isinstance(desc, str) or not desc.strip():
        raise top.bad("description", "is missing: one line saying what the study measures")
    tasks = _tasks(top)
    split = top.string("split", SPLITS, default="report")
    rule = top.string("rule", tuple(RULES))
    table = top.string("table", tuple(TABLES))
    configs: dict[str, str] = {}
    if top.has("configs"):
        ct = _Table(top.get("configs"), "[configs]", path)
        for task in ct.table:
            if task not in tasks:
                raise ct.bad(task, f"is not among the study's tasks {list(tasks)}")
            v = ct.string(task)
            configs[task] = str((Path(path).parent / v) if not Path(v).is_absolute() else Path(v))
        ct.done()
    st = _Table(top.get("seeds", {}), "[seeds]", path)
    report_seeds, cal_seeds = st.seed_range("report"), st.seed_range("calibration")
    st.done()
    tr = _Table(top.get("training", {}), "[training]", path)
    seed = tr.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise tr.bad("seed", f"must be an integer >= 0, got {seed!r}")
    tr.done()
    ep = _Table(top.get("episode", {}), "[episode]", path)
    actuation = ep.string("actuation", ACTUATIONS, default="current")
    episode = EpisodeSettings(perception=ep.boolean("perception", True), actuation=actuation,
                              motor_network=ep.boolean("motor_network", actuation == "current"),
                              kernel=ep.string("kernel", TASK_KERNELS, default="cauchy"))
    ep.done()
    if episode.motor_network and episode.actuation != "current":
        raise ep.bad("motor_network", 'needs actuation = "current" (the network maps forces to motor currents)')
    at = _Table(top.get("arms", {}), "[arms]", path)
    touch = _touch(_Table(at.get("touch"), "[arms.touch]", path)) if at.has("touch") else None
    fixed = _fixed(_Table(at.get("fixed"), "[arms.fixed]", path), tasks) if at.has("fixed") else None
    at.done()
    if touch is None and fixed is None:
        raise KsError("[arms] is empty: give [arms.touch], [arms.fixed] or both", path)
    if not top.has("conditions"):
        raise KsError("[conditions] is missing; name at least one condition, e.g. [conditions.nominal]", path)
    conditions = _conditions(top.get("conditions"), tasks, path)
    if episode.actuation != "current" and any("motor_mismatch" in c for c, _ in conditions):
        raise KsError('[conditions] \'motor_mismatch\' needs [episode] actuation = "current" (it changes the hand\'s '
                      "DC motors; position servos have none)", path)
    top.done()
    spec = StudySpec(name=Path(path).stem, description=desc.strip(), source=str(path), text=text, tasks=tasks,
                     split=split, rule=rule, table=table, report_seeds=report_seeds, calibration_seeds=cal_seeds,
                     train_seed=int(seed), episode=episode, touch=touch, fixed=fixed, conditions=conditions,
                     configs=configs)
    if rule is not None:
        if split != "calibration":
            raise KsError(f"'rule' {rule!r}: a winner is chosen on calibration seeds only; set split = "
                          '"calibration" (and report it with another study on the report seeds)', path)
        problem = RULES[rule].unfit(spec)
        if problem:
            raise KsError(f"'rule' {rule!r} {problem}", path)
    if fixed is not None and fixed.squeeze == "best" and split == "calibration":
        raise KsError('[arms.fixed] \'squeeze\' "best" belongs to a report study (a calibration study sweeps '
                      'squeeze = "grid" with a rule)', path)
    if table is not None:
        problem = TABLES[table].unfit(spec)
        if problem:
            raise KsError(f"'table' {table!r} {problem}", path)
    load_configs(spec)   # a [configs] path that is missing or invalid is refused before any run
    _check_seeds(spec)
    return spec


def shipped_studies() -> dict[str, Path]:
    """The studies shipped in ``ks_cli/data/studies/`` by name (the file's stem), in the names' order."""
    folder = data_path("studies")
    return {p.stem: p for p in sorted(folder.glob("*.toml"), key=lambda p: p.stem)}


def study_path(name_or_path: str | Path) -> Path:
    """A study file: an existing path, or the name of a shipped study."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    shipped = shipped_studies()
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    raise KsError(f"no such study file, and no shipped study of that name (shipped: {', '.join(shipped)}; "
                  "`ks study --list`)", name_or_path)


def load_study(name_or_path: str | Path) -> StudySpec:
    """Read and validate a study file, or a shipped study by name."""
    p = study_path(name_or_path)
    raw = load_toml(p)
    return parse_study(raw, str(p), p.read_text(encoding="utf-8"))


def list_studies() -> list[dict[str, str]]:
    """``[{"name", "description"}]`` of the shipped studies (``ks study --list``)."""
    return [{"name": name, "description": load_study(p).description} for name, p in shipped_studies().items()]


__all__ = ["EpisodeSettings", "FixedArm", "StudySpec", "TouchArm", "list_studies", "load_configs", "load_study",
           "parse_study", "shipped_studies", "study_path"]
