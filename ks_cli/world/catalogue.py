"""The object catalogue: physical specifications of the tabletop objects (numpy only).

Every object is described by a frozen `ObjectSpec` (geometry, mass, friction, colour, the force
above which it breaks or is crushed); `ks_cli.sim.objects.object_body_xml` turns one into an MJCF
``<body>``. Perception (shape priors), the controller (class priors) and the simulator share it.
The body's origin is the centre of the object's axis-aligned bounding box in its *rest pose*
(the identity orientation is the way it stands or lies on a table), so that a body at
``z = TABLE_HEIGHT + spec.half_height`` rests on the table top, and the body position is the
ground-truth centroid that perception estimates.

Shapes and the meaning of ``size`` (all metres)
-----------------------------------------------
``ellipsoid``  ``(ax, ay, az)`` semi-axes along the body's x, y, z.
``sphere``     ``(r,)``.
``cylinder``   ``(r, half_length)``, axis along the body's z.
``box``        ``(hx, hy, hz)`` half sizes.
``bowl``       ``(outer_radius, height, wall_thickness, base_radius)``: a base disc and a ring of
               16 flared wall plates (several geoms in one body).
``tray``       ``(rows, cols, pitch, height, wall_thickness, base_thickness)``: a base plate and
               ``rows + 1`` + ``cols + 1`` walls that make ``rows x cols`` square chambers of inner
               side ``pitch - wall_thickness``; `tray_chamber_centres` gives their centres.

Numbers and where they come from
--------------------------------
* egg: 68 g, mu 0.64 (paper, Section IV); 43 x 57 mm (a medium hen's egg). Break limit 25-50 N
  (``force_limit_range``): hen eggs fail at roughly 25-50 N of quasi-static compression (about
  27-45 N, 6-10 lbf, in the summaries we found; least between the poles, Int. Agrophysics 23:249, 2009);
  ``force_limit`` 25 N is the class prior, the range's weak end. Sources in docs/simulation.md.
* ketchup: 117 g, mu 0.71 (paper); a 55 mm x 190 mm squeeze bottle (a cylinder here; the
  task may override the body with a compliant one through ``Placement.body_xml``).
* grape: about 5 g, 20 mm; soft, crushed at 1.7-6.0 N (``force_limit_range``: wine-grape berries
  rupture at 1.7-4.0 N in compression, Giacosa et al. 2013; table grapes of 20 mm have a
  compression hardness of about 1.5-7.8 N across the OIV firmness classes);
  ``force_limit`` 1.7 N is the class prior, the weak end. Sources in docs/simulation.md.
* plate (220 mm, 15 mm tall), bowl (150 mm, 55 mm tall), egg tray (2 x 3 chambers), and the
  distractors cube (50 mm), cylinder (60 x 100 mm) and sphere (70 mm) have ordinary masses and
  friction coefficients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObjectSpec:
    """A tabletop object.

    Attributes
    ----------
    name : catalogue key (``"egg"``).
    label : the class name perception reports (``"egg"``).
    shape : ``ellipsoid | sphere | cylinder | box | bowl | tray`` (see the module docstring).
    size : shape-specific dimensions in metres (module docstring).
    mass : kg.
    friction : Coulomb sliding friction coefficient mu.
    rgba : colour.
    force_limit : N; the class's nominal break limit (the prior a controller may know: the weak
        end of ``force_limit_range``); ``None`` if it cannot be damaged.
    soft : deformable (a grape) rather than rigid.
    force_limit_range : ``(low, high)`` N, the spread of the break limit over real objects of the
        class (from the literature), for randomising a world's object (`sample_force_limit`);
        ``None`` if it cannot be damaged.
    torsional_friction : m, MuJoCo's torsional friction coefficient of the object's contacts (the
        largest moment about a contact normal per newton of normal force; MuJoCo's default).
    """

    name: str
    label: str
    shape: str
    size: tuple[float, ...]
    mass: float
    friction: float
    rgba: tuple[float, float, float, float]
    force_limit: float | None = None
    soft: bool = False
    force_limit_range: tuple[float, float] | None = None
    torsional_friction: float = 0.005

    @property
    def half_extents(self) -> np.ndarray:
        """Half sizes (3,) of the axis-aligned bounding box in the rest pose (m)."""
        s = self.size
        if self.shape == "ellipsoid":
            return np.array(s[:3], dtype=float)
        if self.shape == "sphere":
            return np.full(3, s[0])
        if self.shape == "cylinder":
            return np.array([s[0], s[0], s[1]])
        if self.shape == "box":
            return np.array(s[:3], dtype=float)
        if self.shape == "bowl":
            return np.array([s[0], s[0], s[1] / 2.0])
        if self.shape == "tray":
            rows, cols, pitch, height, wall = s[0], s[1], s[2], s[3], s[4]
            return np.array([(cols * pitch + wall) / 2.0, (rows * pitch + wall) / 2.0, height / 2.0])
        raise ValueError(f"unknown shape {self.shape!r}")

    @property
    def half_height(self) -> float:
        """Height of the body origin above the supporting surface in the rest pose (m)."""
        return float(self.half_extents[2])

    @property
    def footprint_radius(self) -> float:
        """Radius of a circle around the origin that covers the object's footprint (m)."""
        h = self.half_extents
        return float(math.hypot(h[0], h[1]))


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> tuple[float, float, float, float]:
    return (r, g, b, a)


CATALOGUE: dict[str, ObjectSpec] = {
    "egg": ObjectSpec("egg", "egg", "ellipsoid", (0.0285, 0.0215, 0.0215), 0.068, 0.64,
                      _rgba(0.93, 0.87, 0.75), force_limit=25.0, force_limit_range=(25.0, 50.0)),
    "egg_tray": ObjectSpec("egg_tray", "egg_tray", "tray", (2, 3, 0.055, 0.035, 0.006, 0.010), 0.080, 0.6,
                           _rgba(0.62, 0.55, 0.45)),
    "ketchup": ObjectSpec("ketchup", "ketchup", "cylinder", (0.0275, 0.095), 0.117, 0.71,
                          _rgba(0.80, 0.08, 0.06)),
    "plate": ObjectSpec("plate", "plate", "cylinder", (0.11, 0.0075), 0.350, 0.5, _rgba(0.95, 0.95, 0.95)),
    "grape": ObjectSpec("grape", "grape", "ellipsoid", (0.0110, 0.0100, 0.0100), 0.005, 0.5,
                        _rgba(0.35, 0.55, 0.15), force_limit=1.7, soft=True,
                        force_limit_range=(1.7, 6.0)),
    "bowl": ObjectSpec("bowl", "bowl", "bowl", (0.075, 0.055, 0.005, 0.040), 0.250, 0.5, _rgba(0.25, 0.45, 0.75)),
    "cube": ObjectSpec("cube", "cube", "box", (0.025, 0.025, 0.025), 0.100, 0.6, _rgba(0.9, 0.6, 0.1)),
    "cylinder": ObjectSpec("cylinder", "cylinder", "cylinder", (0.030, 0.050), 0.150, 0.6, _rgba(0.3, 0.7, 0.4)),
    "sphere": ObjectSpec("sphere", "sphere", "sphere", (0.035,), 0.060, 0.6, _rgba(0.7, 0.3, 0.7)),
}
"""The task objects and distractors, by name."""


def sample_force_limit(spec: ObjectSpec, rng: np.random.Generator) -> float | None:
    """A break limit (N) drawn uniformly from ``spec.force_limit_range`` (``spec.force_limit`` when
    the spec gives no range; ``None`` for an object that cannot be damaged)."""
    if spec.force_limit_range is None:
        return spec.force_limit
    lo, hi = spec.force_limit_range
    return float(rng.uniform(lo, hi))


def tray_chamber_centres(spec: ObjectSpec) -> np.ndarray:
    """Centres (rows*cols, 3) of a tray's chambers on its base plate, in the body frame (m)."""
    if spec.shape != "tray":
        raise ValueError(f"{spec.name} is not a tray")
    rows, cols, pitch, height, wall, base = spec.size
    rows, cols = int(rows), int(cols)
    xs = (np.arange(cols) - (cols - 1) / 2.0) * pitch
    ys = (np.arange(rows) - (rows - 1) / 2.0) * pitch
    z = -height / 2.0 + base
    return np.array([[x, y, z] for y in ys for x in xs])
