"""The registry of task conditions a study can run its trials under.

A condition is a named change of the world an episode runs in (a heavier payload, a slippery
object, a push while carrying), set by one physical parameter whose **severity levels** a study
lists (``[conditions.NAME] levels = [...]``, in the parameter's unit). Each condition carries the
physical range of its parameter with the source it is cited from (written down in
docs/simulation.md, "Conditions of the studies", before any result is run); a level outside it
is refused, and so is a condition on a task that cannot express it (pushes on a task with no
carry phase), by name.

``nominal`` is the randomised tabletop of the task config's ``[randomize]`` section (object
pose, size, mass, friction, contact stiffness, sensor noise and the true break limit drawn from
the catalogue's literature range), with no parameter and so no levels. Every other condition is
that tabletop plus its own change. A condition changes the **true world** only (a
`ks_cli.tasks.variation.WorldChange` in the episode options, or the hand's motors): the
controller's priors (the config's ``[object]`` mass, friction and force_limit, the touch arm's
break-limit prior) stay what they were, because a robot is not told that the object is wet or
the bottle full. A perception error (``size_error``) is a sensing error: the perceived width is
wrong, the object is not.

Each condition's `apply` changes the task config, the hand description and the episode options
of one trial. It runs in the worker, looked up here by name, so it is a module-level function;
its randomness (a friction drawn within a level, a push's direction) comes from the trial's seed,
``numpy.random.default_rng([seed, 22, tag])`` with a tag per condition, so that the trial is the
same wherever it runs and the seed's other draws (pose, mass, ...) stay those of ``nominal``:
the conditions are paired on the seeds.

**Companions.** ``[conditions.NAME] with = {OTHER = level, ...}`` adds fixed companion
conditions to every cell of NAME (soft produce that is also wet: ``[conditions.soft] levels =
[0.6, 1.0] with = {slippery = 0.2}``); each companion level is checked against its own range
and tasks. The cell's condition is then the label ``soft+slippery=0.2`` (`condition_label`), and
its severity the level of NAME.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ks_cli.config import HandConfig
from ks_cli.errors import KsError
from ks_cli.tasks.rollout import EpisodeOptions
from ks_cli.tasks.task_config import TaskConfig
from ks_cli.tasks.variation import WorldChange
from ks_cli.world.catalogue import CATALOGUE

#: ``apply(cfg, hand, options, level) -> (cfg, hand, options)``: one trial's task config, hand description and
#: episode options under a condition at one severity level (None for a condition without a parameter).
Apply = Callable[[TaskConfig, HandConfig, EpisodeOptions, "float | None"],
                 "tuple[TaskConfig, HandConfig, EpisodeOptions]"]


@dataclass(frozen=True)
class Condition:
    """A named task condition (module docstring).

    Attributes
    ----------
    name : the study file's ``[conditions.NAME]``.
    description : one line for ``ks study --list`` and the docs.
    apply : how a trial's task config, hand and options change (see `Apply`).
    parameter : what a severity level sets (e.g. ``"mu"``); None: the condition has no levels.
    unit : the parameter's unit (``""`` for a ratio such as mu).
    range : the cited physical range ``(lo, hi)`` of the parameter, inclusive.
    source : where the range comes from (author, year, what was measured).
    tasks : the tasks that can express the condition; None: every task.
    why_not : why the other tasks cannot (named in the refusal).
    """

    name: str
    description: str
    apply: Apply
    parameter: str | None = None
    unit: str = ""
    range: tuple[float, float] | None = None
    source: str = ""
    tasks: tuple[str, ...] | None = None
    why_not: str = ""

    def __post_init__(self) -> None:
        if (self.parameter is None) != (self.range is None):
            raise ValueError(f"condition {self.name!r}: a parameter needs its cited range, and a range its parameter")
        if self.range is not None and (self.range[0] > self.range[1] or not self.source):
            raise ValueError(f"condition {self.name!r}: range must be (lo, hi) with lo <= hi and a source")

    def range_text(self) -> str:
        """``"0.1-0.3 mu (source)"``: the range as the refusals name it."""
        if self.range is None:
            return "no levels"
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.range[0]:g}-{self.range[1]:g}{unit} ({self.parameter}; {self.source})"

    def check_levels(self, levels: list[float] | None, where: str, path: str) -> tuple[float | None, ...]:
        """The condition's severity levels from a study file (``None``: not given), or a `KsError`
        naming ``where`` (the file's key, ``[conditions.NAME] 'levels'``) and the cited range."""
        if self.parameter is None:
            if levels is not None:
                raise KsError(f"{where} is not used: condition '{self.name}' has no parameter (remove 'levels')", path)
            return (None,)
        if levels is None:
            raise KsError(f"{where} is missing: condition '{self.name}' needs levels in {self.range_text()}", path)
        if not levels:
            raise KsError(f"{where} is an empty grid; give at least one level in {self.range_text()}", path)
        lo, hi = self.range  # type: ignore[misc]
        for v in levels:
            if not lo <= v <= hi:
                raise KsError(f"{where} {v:g} is outside the cited range {self.range_text()}", path)
        if len(set(levels)) != len(levels):
            raise KsError(f"{where} repeats a level: {levels}", path)
        return tuple(float(v) for v in levels)

    def check_task(self, task: str, where: str, path: str) -> None:
        """Refuse, by name, a task that cannot express the condition (``where``: ``[conditions]``)."""
        if self.tasks is not None and task not in self.tasks:
            why = f" ({self.why_not})" if self.why_not else ""
            raise KsError(f"{where} '{self.name}' cannot be expressed by task '{task}'{why}; it applies to "
                          f"{', '.join(self.tasks)}", path)


def _rng(options: EpisodeOptions, tag: int) -> np.random.Generator:
    """The condition's own generator of one trial (module docstring)."""
    return np.random.default_rng([int(options.seed), 22, int(tag)])


def _world(options: EpisodeOptions, **changes: Any) -> EpisodeOptions:
    """``options`` with the trial's `WorldChange` extended by ``changes`` (companions add up)."""
    w = options.world if options.world is not None else WorldChange()
    return dataclasses.replace(options, randomize=True, world=dataclasses.replace(w, **changes))


def _nominal(cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions,
             level: float | None) -> tuple[TaskConfig, HandConfig, EpisodeOptions]:
    """Today's randomised tabletop: the config's ``[randomize]`` ranges, no push."""
    return cfg, hand, dataclasses.replace(options, randomize=True, disturb=False)


#: The relative spread of a per-trial draw around a level (slippery, soft): U(1 - s, 1 + s) x level.
SPREAD = 0.1


def _slippery(cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions,
              level: float | None) -> tuple[TaskConfig, HandConfig, EpisodeOptions]:
    """The object's true friction mu ~ level x U(0.9, 1.1), and the pads' contact with it the same:
    MuJoCo's contact takes the larger of the two geoms' friction, so the pads' sliding friction is
    lowered to mu too (a wet or oily object wets the pads; they touch nothing else that matters).

    The torsional friction scales with it: a contact patch's largest frictional moment is
    proportional to mu (``M = c mu a F_n``, the soft-finger limit surface of Howe & Cutkosky 1996 and
    Xydas & Kao 1999), so the object's and the pads' torsional coefficient is the class's nominal one
    (MuJoCo's 5 mm) x mu over the config's dry friction. The dry 5 mm on a wet contact would carry
    much of a wet egg's weight by torsion alone (docs/simulation.md, "slippery")."""
    mu = float(level) * float(_rng(options, 1).uniform(1.0 - SPREAD, 1.0 + SPREAD))  # type: ignore[arg-type]
    torsion = CATALOGUE[cfg.object.kind].torsional_friction * mu / float(cfg.object.friction)
    f = hand.pads.friction
    hand = dataclasses.replace(hand, pads=dataclasses.replace(hand.pads, friction=(min(f[0], mu), min(f[1], torsion), f[2])))
    return cfg, hand, _world(options, friction=mu, torsional_friction=torsion)


def _soft(cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions,
          level: float | None) -> tuple[TaskConfig, HandConfig, EpisodeOptions]:
    """The produce's true break limit ~ level x U(0.9, 1.1) N per contact (the controller's prior is
    the arm's: ``[arms.touch] force_limit_n``, or the config's)."""
    limit = float(level) * float(_rng(options, 2).uniform(1.0 - SPREAD, 1.0 + SPREAD))  # type: ignore[arg-type]
    return cfg, hand, _world(options, force_limit=limit)


def _payload(cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions,
             level: float | None) -> tuple[TaskConfig, HandConfig, EpisodeOptions]:
    """``level`` g of content in the bottle (the pour draws from it) on top of the bottle's randomised
    mass (the config's 117 g, which the controller's prior keeps); the bottle's rigid-body mass
    follows the pour (`ks_cli.tasks.ketchup.KetchupBottle`)."""
    g = float(level)  # type: ignore[arg-type]
    return cfg, hand, _world(options, added_mass=g / 1000.0, content_g=g)


#: s: when a push starts after the hold begins (inside the lift and carry of every task), and how long it lasts
PUSH_DELAY = (0.3, 1.0)
PUSH_DURATION = (0.1, 0.3)


def _push(cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions,
          level: float | None) -> tuple[TaskConfig, HandConfig, EpisodeOptions]:
    """A constant push of ``level`` N on the held object in a uniformly random direction, starting
    U(0.3, 1.0) s after the hold begins and lasting U(0.1, 0.3) s (all from the trial's seed)."""
    rng = _rng(options, 4)
    d = rng.normal(size=3)
    push = d / np.linalg.norm(d) * float(level)  # type: ignore[arg-type]
    delay, duration = float(rng.uniform(*PUSH_DELAY)), float(rng.uniform(*PUSH_DURATION))
    return cfg, hand, _world(dataclasses.replace(options, disturb=False),
                             push=tuple(float(x) for x in push), push_delay=delay, push_duration=duration)


def _fast_carry(cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions,
                level: float | None) -> tuple[TaskConfig, HandConfig, EpisodeOptions]:
    """The tool's speed while the object is lifted and carried at ``level`` m/s (the min-jerk moves'
    peak accelerations scale with the speed squared over the distance); the other moves keep theirs."""
    cfg = dataclasses.replace(cfg, motion=dataclasses.replace(cfg.motion, carry_speed=float(level)))  # type: ignore[arg-type]
    return cfg, hand, dataclasses.replace(options, randomize=True, disturb=False)


def _size_error(cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions,
                level: float | None) -> tuple[TaskConfig, HandConfig, EpisodeOptions]:
    """The perceived object width off by ``level`` mm, its sign drawn per trial (a depth-camera bias
    on the width the Eq. 7 mapping sizes the grasp from); the object itself is unchanged."""
    sign = 1.0 if _rng(options, 5).random() < 0.5 else -1.0
    return cfg, hand, _world(options, size_bias=sign * float(level) / 1000.0)  # type: ignore[arg-type]


#: Coulomb friction of a mismatched motor: up to this fraction x (level / 100) of the joint's torque limit
MOTOR_FRICTION = 0.1
#: Motor sets ("robots") per motor_mismatch level: trial seed s runs set s % MOTOR_SETS, whose network
#: was calibrated on presses of that set's motors (ks_cli.studies.training.train_mismatched_motors)
MOTOR_SETS = 4


def motor_set(hand: HandConfig, level: float, k: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Motor set ``k`` of a motor_mismatch level: ``(gain, friction)`` per hand motor, each motor's true torque
    per amp U(1 - l, 1 + l) x the model's (l = level / 100) and its joint's Coulomb friction U(0, 0.1 l) x
    its torque limit (N m). Drawn from ``default_rng([22, 6, round(level * 1000), k])``: a set is the same
    in every study and worker."""
    from ks_cli.sim.robot import hand_torque_limit

    frac = float(level) / 100.0
    rng = np.random.default_rng([22, 6, int(round(float(level) * 1000)), int(k)])
    n = len(hand.joints)
    gain = rng.uniform(1.0 - frac, 1.0 + frac, size=n)
    friction = rng.uniform(0.0, MOTOR_FRICTION * frac, size=n) * np.asarray(hand_torque_limit(hand), dtype=float)
    return tuple(float(g) for g in gain), tuple(float(f) for f in friction)


def _motor_mismatch(cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions,
                    level: float | None) -> tuple[TaskConfig, HandConfig, EpisodeOptions]:
    """Hand motors unlike their model: the trial runs motor set ``seed % MOTOR_SETS`` of the level
    (`motor_set`). The controller's motor model and current loop stay nominal; the network in the loop
    is the one calibrated on that set's presses (the study runner's, by ``WorldChange.motor_set``)."""
    k = int(options.seed) % MOTOR_SETS
    gain, friction = motor_set(hand, float(level), k)  # type: ignore[arg-type]
    return cfg, hand, _world(options, motor_gain=gain, motor_friction=friction, motor_set=(float(level), k))  # type: ignore[arg-type]


def mismatch_sets(conditions: Any, hand: HandConfig) -> dict[tuple[float, int], Any]:
    """Every motor set a study's conditions (``StudySpec.conditions``) run: ``{(level, k): (gain, friction)}``."""
    levels: set[float] = set()
    for label, sevs in conditions:
        name, companions = parse_label(label)
        if name == "motor_mismatch":
            levels.update(float(v) for v in sevs)
        levels.update(float(v) for other, v in companions if other == "motor_mismatch")
    return {(lv, k): motor_set(hand, lv, k) for lv in sorted(levels) for k in range(MOTOR_SETS)}


#: name -> `Condition` (docs/simulation.md, "Conditions of the studies", has the sources in full).
CONDITIONS: dict[str, Condition] = {
    "nominal": Condition(
        name="nominal",
        description="the randomised tabletop of the task config's [randomize] section (pose, size, mass, friction, "
                    "stiffness, sensor noise, break limit from the catalogue's literature range); no push",
        apply=_nominal),
    "slippery": Condition(
        name="slippery",
        description="a wet or oily object: true mu = level x U(0.9, 1.1) per trial (pads and object); the "
                    "controller's friction prior stays the config's",
        apply=_slippery, parameter="mu", range=(0.1, 0.3),
        source="lubricated contacts: greasy steel mu_s 0.16-0.23, oil-/detergent-wetted rubber below water-wetted, "
               "wet skin; docs/simulation.md"),
    "soft": Condition(
        name="soft",
        description="soft produce (raspberry, strawberry, ripe grape): true break limit = level x U(0.9, 1.1) N "
                    "per contact; the controller's prior stays the arm's",
        apply=_soft, parameter="break_limit", unit="N", range=(0.5, 1.5),
        source="soft berries handled by tactile grippers (FORTE, Shang et al. 2025) below the wine-grape "
               "rupture range 1.7-4 N (Giacosa et al. 2013); docs/simulation.md",
        tasks=("grape",), why_not="only the grape is soft produce: the egg breaks at >= 25 N and the ketchup "
                                  "bottle cannot break"),
    "payload": Condition(
        name="payload",
        description="an unknown content of level g in the bottle (its mass follows the pour); the controller's "
                    "mass prior stays the config's 117 g",
        apply=_payload, parameter="content", unit="g", range=(50.0, 500.0),
        source="household squeeze bottles and cups of 50-500 ml (issue 22); docs/simulation.md",
        tasks=("ketchup",), why_not="only the ketchup bottle holds a content: the egg and the grape are solid"),
    "push": Condition(
        name="push",
        description="a push of level N on the held object, U(0.1, 0.3) s long, U(0.3, 1.0) s into the hold, in a "
                    "random direction",
        apply=_push, parameter="push", unit="N", range=(1.0, 5.0),
        source="bumps and tugs on a held object (Romano et al. 2011's disturbance tests; the paper's robust "
               "grasping 'against external disturbances'); docs/simulation.md"),
    "fast_carry": Condition(
        name="fast_carry",
        description="lift and carry at level m/s (higher arm accelerations); the other moves keep the config's "
                    "speed",
        apply=_fast_carry, parameter="carry_speed", unit="m/s", range=(0.25, 1.0),
        source="pick-and-place tool speeds of collaborative arms (1 m/s under ISO/TS 15066, Weitschat et al. "
               "2017; Franka Panda's Cartesian limit 1.7 m/s); docs/simulation.md"),
    "size_error": Condition(
        name="size_error",
        description="the perceived object width off by level mm (sign drawn per trial): a sensing error, the "
                    "object is unchanged",
        apply=_size_error, parameter="size_error", unit="mm", range=(0.0, 5.0),
        source="RGB-D depth accuracy of 2.5-5 mm at 1 m (Intel RealSense D400: < 1 % of the distance); "
               "docs/simulation.md"),
    "motor_mismatch": Condition(
        name="motor_mismatch",
        description="hand motors unlike their model: torque per amp x U(1 - l, 1 + l) per motor, Coulomb "
                    "friction up to 0.1 l x the torque limit per joint (l = level/100), 4 motor sets per level, "
                    "the network calibrated on each set's presses; needs current actuation",
        apply=_motor_mismatch, parameter="gain_error", unit="%", range=(0.0, 20.0),
        source="the torque constant varies with temperature and unit (issue 22's +-20 %); docs/simulation.md"),
}


def get_condition(name: str, where: str = "conditions", path: str = "") -> Condition:
    """The registered condition ``name``, or a `KsError` listing the known ones."""
    if name not in CONDITIONS:
        raise KsError(f"{where} '{name}' is not a known condition (known: {', '.join(sorted(CONDITIONS))})",
                      path or None)
    return CONDITIONS[name]


def condition_label(name: str, companions: dict[str, float] | None = None) -> str:
    """The cell's condition: ``name``, or ``name+other=level+...`` with fixed companions (sorted)."""
    return name + "".join(f"+{k}={v:g}" for k, v in sorted((companions or {}).items()))


def parse_label(label: str) -> tuple[str, tuple[tuple[str, float], ...]]:
    """``(name, ((companion, level), ...))`` of a `condition_label`."""
    name, *rest = label.split("+")
    return name, tuple((k, float(v)) for k, v in (r.split("=", 1) for r in rest))


def apply_condition(label: str, cfg: TaskConfig, hand: HandConfig, options: EpisodeOptions,
                    severity: float | None) -> tuple[TaskConfig, HandConfig, EpisodeOptions]:
    """One trial under the cell's condition ``label`` at ``severity``: the companions at their fixed levels
    first, then the condition itself (each a `Condition.apply`)."""
    name, companions = parse_label(label)
    for other, level in companions:
        cfg, hand, options = CONDITIONS[other].apply(cfg, hand, options, level)
    return CONDITIONS[name].apply(cfg, hand, options, severity)


__all__ = ["CONDITIONS", "MOTOR_SETS", "Condition", "apply_condition", "condition_label", "get_condition",
           "mismatch_sets", "motor_set", "parse_label"]
