"""Task configurations (``ks_cli/data/<task>.toml``) as validated, frozen dataclasses.

Every key of a section is required (a typo or an omission is a `KsError` naming the file and
the key) except the ones documented as optional; values are range-checked (a negative mass or
``mu <= 0`` is an error, not a simulation that blows up later). Unknown keys are refused too, so
that a misspelt option never silently falls back to a default. See ``docs/tasks.md`` for the
meaning of every key.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from ks_cli.config import load_toml
from ks_cli.control.kinematics import FINGERS  # the one definition of the finger names
from ks_cli.errors import KsError
from ks_cli.resources import task_config_path
from ks_cli.tasks.task_tables import Section as _Section

TASKS = ("egg", "ketchup", "grape")


@dataclass(frozen=True)
class SimConfig:
    timestep: float          # s (1-2 kHz)
    control_rate: float      # Hz (>= 500)
    max_duration: float      # s: an episode that runs longer fails
    settle_time: float       # s of free simulation before the task starts


@dataclass(frozen=True)
class ObjectConfig:
    kind: str                # catalogue name of the object to grasp
    position: tuple[float, float]   # x, y on the table (m, robot base frame)
    yaw_deg: float
    mass: float              # kg
    friction: float          # Coulomb mu
    force_limit: float       # N per contact: above it the object is damaged


@dataclass(frozen=True)
class TargetConfig:
    kind: str                # catalogue name of the receptacle (egg_tray, plate, bowl)
    position: tuple[float, float]
    yaw_deg: float


@dataclass(frozen=True)
class GraspConfig:
    fingers: tuple[str, ...]  # the fingers that grasp (tripod: thumb, index, middle)
    force_min: float          # N: grip floor of the regulation
    force_max: float          # N: ceiling of the regulation
    margin_target: float      # friction margin to keep (0 = on the cone, 1 = no tangential load)
    safety: float             # never above safety * force_limit
    gain: float               # synergy units per N per s
    open_loop_squeeze: float  # --no-tactile: fixed squeeze beyond the surface (synergy units)
    close_time: float         # s to close the hand onto the object
    grasp_height: float       # m: height of the grasp point above the object's base
    table_clearance: float    # m: lowest hand link above the table at the grasp (< 0: the fingertips
                              # slide on the table, as when picking up a small object)
    regulation: str = "band"  # touch: "band" (the paper's force window force_min..force_max; ks_cli.control.grasp) or
                              # "slip" (load-following, slip-aware; ks_cli.control.slip)
    close_speed: float = 0.0  # rad/s: the grasping fingers' commanded joint speed is capped at this during the close
                              # (every arm: the close is shared); 0: the plan's min-jerk close, uncapped
    contact_force: float = 0.0  # N: touch stops the close where a grasping pad senses more than this (a guarded
                                # close, both regulators); 0: the band closes to e_g, the slip regulator stops at [slip] floor
    open_clearance: float | None = None  # m: the pre-grasp opening, fingertips outside the perceived surface (every
                                         # arm); None (the key absent): the grasp style's default
                                         # (`ks_cli.tasks.planning.OPEN_CLEARANCE`: 25 mm top, 30 mm side)


@dataclass(frozen=True)
class SlipSection:
    """``[slip]``: the slip-aware regulator's parameters (`ks_cli.control.slip.SlipConfig`; the
    class's force limit comes from ``[object] force_limit``, the margin and gain from ``[grasp]``)."""

    floor: float = 0.15           # N: the least grip force kept
    detect_margin: float = 0.1    # slip when the tangential/normal ratio is within this fraction of the cone
    rate_threshold: float = 2.0   # N/s of filtered tangential force rise (ratio above half the cone)
    rate_tau: float = 0.01        # s
    boost: float = 0.5            # the target jumps to (1 + boost) x the grip at a slip onset
    hold: float = 0.2             # s
    relax_time: float = 0.3       # s
    max_rate: float = 0.05        # synergy units per s: the squeeze's speed limit
    ratio_tau: float = 0.0        # s: > 0, the ratio cue low-passed and armed at the settled grasp's working ratios
    load_tau: float = 0.0         # s: > 0, the target and the rate cue from the load vector low-passed over this


@dataclass(frozen=True)
class MotionConfig:
    approach_height: float    # m above the grasp point
    lift_height: float        # m lift before carrying
    carry_height: float       # m above the table while carrying
    speed: float              # m/s Cartesian speed of the tool
    place_height: float       # m above the receptacle's top at release
    carry_speed: float = 0.0  # m/s of the lift and carry (0: ``speed``; the fast_carry condition sets it)


@dataclass(frozen=True)
class ManipulationConfig:
    kind: str                 # "align" (egg), "pour" (ketchup), "none" (grape)
    rotate_deg: float         # arm rotation during the manipulation (pour: 180)
    duration: float           # s
    synergy_delta: tuple[float, ...]  # e_m end minus e_m start along the synergies (via-point)
    target_min: float         # pour: poured amount range (g); unused otherwise
    target_max: float


@dataclass(frozen=True)
class PerceptionConfig:
    enabled: bool
    camera_position: tuple[float, float, float]
    camera_target: tuple[float, float, float]
    width: int
    height: int
    noise: bool


@dataclass(frozen=True)
class RandomizeConfig:
    position: float           # m, uniform +- on x and y
    yaw_deg: float            # deg, uniform +-
    mass: float               # relative, uniform +-
    friction: float           # relative, uniform +-
    noise_scale: float        # sensor noise multiplied by U(1, 1 + noise_scale)
    disturbance: float        # N: peak of a random push on the held object (0: none)
    disturbance_duration: float  # s
    size: float = 0.0         # relative, uniform +- on every length of the object (optional key)
    force_limit: tuple[float, float] = (0.0, 0.0)   # N, break limit ~ U(lo, hi); (0, 0): the catalogue's force_limit_range
    stiffness: float = 0.0    # relative, uniform +- on the object's contact stiffness (optional key)


@dataclass(frozen=True)
class SuccessConfig:
    place_tolerance: float    # m: object within this of the target (egg: chamber centre)
    drop_height: float        # m: object below this height above the table while carried = dropped


@dataclass(frozen=True)
class SeedsConfig:
    """Seed ranges: constants tuned on trials were tuned on ``calibration`` (inclusive); reported
    trials must use seeds outside it."""

    calibration: tuple[int, int] = (1000, 1099)

    def overlaps(self, lo: int, hi: int) -> bool:
        return not (hi < self.calibration[0] or lo > self.calibration[1])


@dataclass(frozen=True)
class TaskConfig:
    """A validated task description."""

    task: str
    sim: SimConfig
    object: ObjectConfig
    target: TargetConfig
    grasp: GraspConfig
    motion: MotionConfig
    manipulation: ManipulationConfig
    perception: PerceptionConfig
    randomize: RandomizeConfig
    success: SuccessConfig
    seeds: SeedsConfig = None  # type: ignore[assignment]
    slip: SlipSection = field(default_factory=SlipSection)
    source: str = ""
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (stored in the run artifact's ``config``)."""
        out: dict[str, Any] = {"task": self.task, "source": self.source}
        for f in fields(self):
            v = getattr(self, f.name)
            if hasattr(v, "__dataclass_fields__"):
                out[f.name] = {g.name: (list(x) if isinstance(x := getattr(v, g.name), tuple) else x)
                               for g in fields(v)}
        return out

    def with_object(self, **changes: Any) -> TaskConfig:
        """A copy with some `ObjectConfig` fields replaced (randomisation)."""
        return replace(self, object=replace(self.object, **changes))


def default_config_path(task: str) -> Path:
    """The shipped ``ks_cli/data/<task>.toml``; an unknown task is a `KsError`."""
    if task not in TASKS:
        raise KsError(f"unknown task '{task}' (expected one of {', '.join(TASKS)})")
    return task_config_path(task)


def parse_task_config(raw: dict[str, Any], source: str = "<config>") -> TaskConfig:
    """Validate a parsed TOML document into a `TaskConfig` (raises `KsError` naming ``source``)."""
    path = source
    task = raw.get("task")
    if task is None:
        raise KsError("task config lacks the key 'task'", path)
    if task not in TASKS:
        raise KsError(f"task config 'task' must be one of {', '.join(TASKS)}, got {task!r}", path)
    if "tactile" in raw:   # the sensor is the hand's: one place for its rate, latency, noise and range
        raise KsError("task config has a [tactile] section: the fingertip sensors are part of the hand (set them "
                      "in the hand config's [tactile]; [randomize] noise_scale scales their noise per task)", path)
    known = {"task", "sim", "object", "target", "grasp", "motion", "manipulation", "perception", "seeds",
             "randomize", "success", "slip"}
    extra = sorted(set(raw) - known)
    if extra:
        raise KsError(f"task config has unknown sections or keys {extra}", path)

    s = _Section(raw, "sim", path)
    sim = SimConfig(timestep=s.num("timestep", lo=1e-4, hi=2e-3),
                    control_rate=s.num("control_rate", lo=500.0, hi=2000.0),
                    max_duration=s.num("max_duration", lo=0.0, lo_open=True),
                    settle_time=s.num("settle_time", lo=0.0))
    s.done()
    if sim.control_rate * sim.timestep > 1.0 + 1e-9:
        raise KsError("task config [sim] control_rate must not exceed the simulation rate 1/timestep", path)

    s = _Section(raw, "object", path)
    obj = ObjectConfig(kind=s.string("kind"), position=s.vector("position", 2), yaw_deg=s.num("yaw_deg"),
                       mass=s.num("mass", lo=0.0, lo_open=True, hi=5.0),
                       friction=s.num("friction", lo=0.0, lo_open=True, hi=3.0),
                       force_limit=s.num("force_limit", lo=0.0, lo_open=True))
    s.done()

    s = _Section(raw, "target", path)
    tgt = TargetConfig(kind=s.string("kind"), position=s.vector("position", 2), yaw_deg=s.num("yaw_deg"))
    s.done()

    s = _Section(raw, "grasp", path)
    grasp = GraspConfig(fingers=s.strings("fingers", FINGERS),
                        force_min=s.num("force_min", lo=0.0, lo_open=True),
                        force_max=s.num("force_max", lo=0.0, lo_open=True),
                        margin_target=s.num("margin_target", lo=0.0, hi=0.95),
                        safety=s.num("safety", lo=0.0, lo_open=True, hi=1.0),
                        gain=s.num("gain", lo=0.0, lo_open=True),
                        open_loop_squeeze=s.num("open_loop_squeeze"),
                        close_time=s.num("close_time", lo=0.0, lo_open=True),
                        grasp_height=s.num("grasp_height", lo=0.0),
                        table_clearance=s.num("table_clearance", lo=-0.02, hi=0.05),
                        regulation=s.string("regulation", ("band", "slip"), optional=True, default="band"),
                        close_speed=s.num("close_speed", lo=0.0, optional=True, default=0.0),
                        contact_force=s.num("contact_force", lo=0.0, optional=True, default=0.0),
                        open_clearance=s.num("open_clearance", lo=0.0, lo_open=True, hi=0.06)
                        if "open_clearance" in s.table else None)
    s.done()
    s = _Section(raw, "slip", path, optional=True)
    d = SlipSection()
    slip = SlipSection(floor=s.num("floor", lo=0.0, optional=True, default=d.floor),
                       detect_margin=s.num("detect_margin", lo=0.0, hi=0.9, optional=True, default=d.detect_margin),
                       rate_threshold=s.num("rate_threshold", lo=0.0, lo_open=True, optional=True,
                                            default=d.rate_threshold),
                       rate_tau=s.num("rate_tau", lo=0.0, lo_open=True, hi=1.0, optional=True, default=d.rate_tau),
                       boost=s.num("boost", lo=0.0, hi=5.0, optional=True, default=d.boost),
                       hold=s.num("hold", lo=0.0, hi=5.0, optional=True, default=d.hold),
                       relax_time=s.num("relax_time", lo=0.0, lo_open=True, hi=10.0, optional=True,
                                        default=d.relax_time),
                       max_rate=s.num("max_rate", lo=0.0, lo_open=True, optional=True, default=d.max_rate),
                       ratio_tau=s.num("ratio_tau", lo=0.0, hi=1.0, optional=True, default=d.ratio_tau),
                       load_tau=s.num("load_tau", lo=0.0, hi=1.0, optional=True, default=d.load_tau))
    s.done()
    if "thumb" not in grasp.fingers or len(grasp.fingers) < 2:
        raise KsError("task config [grasp] 'fingers' must include the thumb and at least one finger", path)
    if grasp.force_max < grasp.force_min:
        raise KsError("task config [grasp] 'force_max' must be >= 'force_min'", path)
    if grasp.force_min >= grasp.safety * obj.force_limit:
        raise KsError(f"task config [grasp] 'force_min' ({grasp.force_min:g} N) must be below safety * "
                      f"[object] force_limit ({grasp.safety * obj.force_limit:g} N)", path)

    s = _Section(raw, "motion", path)
    motion = MotionConfig(approach_height=s.num("approach_height", lo=0.0, lo_open=True),
                          lift_height=s.num("lift_height", lo=0.0, lo_open=True),
                          carry_height=s.num("carry_height", lo=0.0, lo_open=True),
                          speed=s.num("speed", lo=0.0, lo_open=True, hi=2.0),
                          place_height=s.num("place_height", lo=0.0),
                          carry_speed=s.num("carry_speed", lo=0.0, hi=2.0, optional=True, default=0.0))
    s.done()

    s = _Section(raw, "manipulation", path)
    kind = s.string("kind", ("align", "pour", "none"))
    man = ManipulationConfig(kind=kind, rotate_deg=s.num("rotate_deg", lo=-360.0, hi=360.0),
                             duration=s.num("duration", lo=0.0),
                             synergy_delta=tuple(float(x) for x in s._raw("synergy_delta")),
                             target_min=s.num("target_min", lo=0.0, optional=True, default=0.0),
                             target_max=s.num("target_max", lo=0.0, optional=True, default=0.0))
    s.done()
    if not all(np.isfinite(man.synergy_delta)):
        raise KsError("task config [manipulation] 'synergy_delta' must be finite numbers", path)
    if kind == "pour" and not (0 < man.target_min < man.target_max):
        raise KsError("task config [manipulation] pour needs 0 < target_min < target_max (g)", path)

    s = _Section(raw, "perception", path)
    per = PerceptionConfig(enabled=s.boolean("enabled"), camera_position=s.vector("camera_position", 3),
                           camera_target=s.vector("camera_target", 3), width=s.integer("width", lo=16),
                           height=s.integer("height", lo=16), noise=s.boolean("noise"))
    s.done()

    s = _Section(raw, "randomize", path)
    rnd = RandomizeConfig(position=s.num("position", lo=0.0, hi=0.1), yaw_deg=s.num("yaw_deg", lo=0.0, hi=180.0),
                          mass=s.num("mass", lo=0.0, hi=0.9), friction=s.num("friction", lo=0.0, hi=0.9),
                          noise_scale=s.num("noise_scale", lo=0.0),
                          disturbance=s.num("disturbance", lo=0.0, hi=20.0),
                          disturbance_duration=s.num("disturbance_duration", lo=0.0, hi=2.0),
                          size=s.num("size", lo=0.0, hi=0.3, optional=True, default=0.0),
                          force_limit=s.vector("force_limit", 2, optional=True, default=(0.0, 0.0)),
                          stiffness=s.num("stiffness", lo=0.0, hi=0.75, optional=True, default=0.0))
    if rnd.force_limit[0] > rnd.force_limit[1] or rnd.force_limit[0] < 0:
        raise KsError(f"task config [randomize] 'force_limit' must be [lo, hi] with 0 <= lo <= hi, got "
                      f"{list(rnd.force_limit)}", path)
    s.done()

    s = _Section(raw, "success", path)
    suc = SuccessConfig(place_tolerance=s.num("place_tolerance", lo=0.0, lo_open=True),
                        drop_height=s.num("drop_height", lo=0.0))
    s.done()

    seeds = SeedsConfig()
    if "seeds" in raw:
        s = _Section(raw, "seeds", path)
        cal = s.vector("calibration", 2)
        if not all(float(c).is_integer() for c in cal) or cal[0] < 0 or cal[0] > cal[1]:
            raise KsError(f"task config [seeds] 'calibration' must be two integers 0 <= lo <= hi, got {list(cal)}", path)
        seeds = SeedsConfig(calibration=(int(cal[0]), int(cal[1])))
        s.done()

    return TaskConfig(task=str(task), sim=sim, object=obj, target=tgt, grasp=grasp, motion=motion,
                      manipulation=man, perception=per, randomize=rnd, success=suc, seeds=seeds, slip=slip,
                      source=str(source), raw=raw)


def load_task_config(task: str, path: str | Path | None = None) -> TaskConfig:
    """Load ``ks_cli/data/<task>.toml`` (or ``path``) and check that it describes ``task``."""
    p = Path(path) if path is not None else default_config_path(task)
    if task not in TASKS:
        raise KsError(f"unknown task '{task}' (expected one of {', '.join(TASKS)})")
    cfg = parse_task_config(load_toml(p), str(p))
    if cfg.task != task:
        raise KsError(f"config describes task '{cfg.task}', not '{task}'", p)
    return cfg
