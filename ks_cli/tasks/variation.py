"""What varies between the episodes of a task: the randomised tabletop (`Variation`).

`sample_variation` draws one episode's object placement, mass, friction, size, stiffness, break
limit, sensor noise and (with ``--disturb``) the push on the held object from the task config's
``[randomize]`` ranges; `scaled_spec` scales an object's lengths. A study condition
(`ks_cli.studies.conditions`) changes one trial's true world beyond those ranges with a
`WorldChange` (`with_change`): the object's true friction, break limit, mass and content, a
push while it is carried, and the error of its perceived size. The controller's priors (the
config's ``[object]`` mass, friction and force_limit) are not changed: it is not told.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ks_cli.tasks.task_config import TaskConfig
from ks_cli.world.catalogue import CATALOGUE, ObjectSpec, sample_force_limit


@dataclass(frozen=True)
class Variation:
    """The randomised properties of one episode (what a real tabletop varies)."""

    dxy: tuple[float, float] = (0.0, 0.0)
    dyaw: float = 0.0
    target_dxy: tuple[float, float] = (0.0, 0.0)
    mass_scale: float = 1.0
    friction_scale: float = 1.0
    size_scale: float = 1.0
    force_limit: float | None = None
    noise_scale: float = 1.0
    stiffness_scale: float = 1.0
    disturbance: np.ndarray | None = None
    disturbance_delay: float = 0.0
    change: WorldChange | None = None   # a study condition's change of the true world (None: none)


@dataclass(frozen=True)
class WorldChange:
    """What a study condition changes in one trial's world, drawn by the condition from the trial's seed
    (None: as the config's randomisation draws it). Units: N, kg, g, s, m."""

    friction: float | None = None      # true Coulomb mu of the object (its contact with the pads too)
    torsional_friction: float | None = None   # m: the object's (and the pads') torsional friction coefficient
    force_limit: float | None = None   # N: the true break limit (a fragile object)
    added_mass: float = 0.0            # kg on top of the randomised mass (a bottle's content)
    content_g: float | None = None     # g of content in a bottle: it pours out, and the mass follows it
    push: tuple[float, float, float] | None = None   # N: a constant push on the held object
    push_delay: float = 0.0            # s after the hold starts
    push_duration: float = 0.0         # s
    size_bias: float = 0.0             # m: perceived object width minus the measured one (a sensing error)
    motor_gain: tuple[float, ...] | None = None      # true / modelled torque per amp per hand motor
    motor_friction: tuple[float, ...] | None = None  # N m Coulomb friction per hand joint
    motor_set: tuple[float, int] | None = None       # (level, k): which calibrated motor set these motors are

    def metrics(self) -> dict[str, float]:
        """The trial's drawn values as episode metrics (``condition_*``)."""
        out: dict[str, float] = {}
        for k in ("friction", "force_limit", "content_g"):
            v = getattr(self, k)
            if v is not None:
                out[f"condition_{k}"] = float(v)
        if self.push is not None:
            out.update(condition_push_n=float(np.linalg.norm(self.push)), condition_push_delay=self.push_delay,
                       condition_push_duration=self.push_duration)
        if self.size_bias:
            out["condition_size_bias"] = float(self.size_bias)
        if self.motor_gain is not None:
            g = np.asarray(self.motor_gain)
            out.update(condition_motor_gain_min=float(g.min()), condition_motor_gain_max=float(g.max()))
        if self.motor_friction is not None:
            out["condition_motor_friction_max"] = float(np.max(self.motor_friction))
        return out


def with_change(v: Variation, change: WorldChange | None) -> Variation:
    """``v`` under a condition's `WorldChange` (the push replaces any ``--disturb`` push)."""
    if change is None:
        return v
    v = replace(v, change=change)
    if change.push is not None:
        v = replace(v, disturbance=np.asarray(change.push, dtype=float), disturbance_delay=float(change.push_delay))
    return v


def sample_variation(cfg: TaskConfig, rng: np.random.Generator, *, disturb: bool = False) -> Variation:
    """Draw one `Variation` from the config's ``[randomize]`` ranges (the push only with ``disturb``)."""
    r = cfg.randomize
    dxy = rng.uniform(-r.position, r.position, size=2)
    dyaw = float(np.deg2rad(rng.uniform(-r.yaw_deg, r.yaw_deg)))
    tdxy = rng.uniform(-r.position, r.position, size=2) * 0.5
    push = None
    d = rng.normal(size=3)
    mag = rng.uniform(0.5, 1.0)
    if disturb and r.disturbance > 0:
        push = d / np.linalg.norm(d) * r.disturbance * mag
    delay = float(rng.uniform(0.3, 2.0))
    mass = 1.0 + rng.uniform(-r.mass, r.mass)
    fric = 1.0 + rng.uniform(-r.friction, r.friction)
    noise = 1.0 + rng.uniform(0.0, r.noise_scale)
    size = 1.0 + rng.uniform(-r.size, r.size)
    lo, hi = r.force_limit
    if hi > 0:                                     # the config's own range
        limit = float(rng.uniform(lo, hi))
    else:                                          # the catalogue's literature range (docs/simulation.md)
        limit = sample_force_limit(CATALOGUE[cfg.object.kind], rng)
    # drawn last, and only when randomised, so that the other draws of a seed stay what they were
    stiff = 1.0 + float(rng.uniform(-r.stiffness, r.stiffness)) if r.stiffness > 0 else 1.0
    return Variation(dxy=(float(dxy[0]), float(dxy[1])), dyaw=dyaw, target_dxy=(float(tdxy[0]), float(tdxy[1])), mass_scale=mass, friction_scale=fric, size_scale=size,
                     force_limit=limit, noise_scale=noise, stiffness_scale=stiff, disturbance=push,
                     disturbance_delay=delay)


def scaled_spec(spec: ObjectSpec, scale: float) -> ObjectSpec:
    """The spec with every length scaled (a smaller or larger egg of the same shape)."""
    if scale == 1.0:
        return spec
    if spec.shape in ("ellipsoid", "sphere", "cylinder", "box"):
        return replace(spec, size=tuple(float(s) * scale for s in spec.size))
    return spec
