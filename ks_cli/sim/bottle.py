"""The squeezable ketchup bottle and its pour (the ketchup task's mechanics).

`ketchup_body_xml` builds a bottle whose squeeze is a real mechanism: a rigid bottom, shoulder
and nozzle (full radius) and, around the middle band, ``n_walls`` wall plates on radial slide
joints with stiffness and damping (a compliant wall). Finger pressure pushes the plates in; the
plates collide with the fingers, the table and other objects, not with each other (``contype=1
conaffinity=2``). `PourModel` turns the plates' inward displacements into a squeezed volume
``dV = eta * sum(A_wall * u_k)``, which stands for the bottle's overpressure (the plates' springs
are the elasticity of the wall and its content). Ketchup is a yield-stress fluid: it flows
through the nozzle at ``Q = flow_gain * max(0, dV - yield_ml)`` (ml/s) while the squeeze lasts,
and only in proportion to how far the opening points down (``s = clip((c - c0)/(1 - c0), 0,
1)`` with ``c = -z_bottle . z_world``); upright or unsqueezed, nothing pours. Poured mass
integrates ``density * s * Q`` up to the bottle's content. The stream flies ballistically from the
nozzle and is booked where it first meets a geom (`PourModel.landing`), so `PourModel.landed_g`
tells how much reached the plate. (Simplifications: the plates do not
move further in as ketchup leaves, and the bottle's rigid-body mass is not reduced: at most a few
tens of grams of 117 g.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ks_cli.errors import KsError
from ks_cli.sim.mechanics import body_id, subtree_geoms
from ks_cli.sim.objects import contact_attrs


@dataclass(frozen=True)
class BottleParams:
    """The compliant ketchup bottle (SI units).

    n_walls : wall plates around the middle band.
    wall_thickness : m.  travel : maximum inward displacement of a plate (m).
    stiffness : N/m per plate.  damping : N s/m per plate.  wall_mass : kg per plate (heavy
        enough that MuJoCo's mass-scaled soft contact stays stiff: ~1 mm at 4 N).
    solref : contact solref of the plates (stiffer than MuJoCo's default 0.02 s).
    band_half_height : half height of the squeezable band, centred on the bottle (m).
    nozzle_length, nozzle_radius : the rigid nozzle at the top (m), inside the bottle's height.
    """

    n_walls: int = 8
    wall_thickness: float = 0.004
    travel: float = 0.006
    stiffness: float = 1000.0
    damping: float = 3.0
    wall_mass: float = 0.008
    solref: tuple[float, float] = (0.004, 1.0)
    band_half_height: float = 0.045
    nozzle_length: float = 0.018
    nozzle_radius: float = 0.009


def _v(x: Any) -> str:
    return " ".join(f"{float(a):.8g}" for a in np.atleast_1d(x))


def ketchup_body_xml(spec: Any, name: str = "ketchup", pos: Any = (0.0, 0.0, 0.0),
                     quat_wxyz: Any = (1.0, 0.0, 0.0, 0.0), *, free: bool = True,
                     params: BottleParams = BottleParams(), group: int = 0, indent: str = "    ") -> str:
    """MJCF ``<body>`` of a squeezable bottle for ``Placement(..., body_xml=...)``.

    ``spec`` is a cylinder `ObjectSpec` (``size = (radius, half_length)``, mass, friction); the
    body is named ``name`` with a free joint ``<name>_free``, rigid geoms ``<name>_g0..g3``, wall
    bodies/joints/geoms ``<name>_wall<k>`` and a site ``<name>_opening`` at the nozzle tip (body
    ``+z``). Total mass equals ``spec.mass``. The outer envelope equals the plain cylinder's.
    """
    if getattr(spec, "shape", None) != "cylinder":
        raise KsError(f"the ketchup bottle needs a cylinder spec, got {getattr(spec, 'shape', spec)!r}")
    r, h = float(spec.size[0]), float(spec.size[1])
    p = params
    hb = p.band_half_height
    if not (0 < hb < h - p.nozzle_length - 0.005) or p.n_walls < 3:
        raise KsError("bottle params: band_half_height must leave room for the shoulder and nozzle; n_walls >= 3")
    r_core = r - p.wall_thickness - p.travel - 0.001
    if r_core <= 0.003:
        raise KsError("bottle params: wall thickness + travel exceed the bottle's radius")
    fr = contact_attrs(spec)
    rgba = _v(spec.rgba)
    wall_total = p.n_walls * p.wall_mass
    if wall_total >= spec.mass:
        raise KsError("bottle params: the walls weigh more than the bottle")
    # rigid parts: bottom, shoulder, nozzle, core (mass split by volume)
    sh_top = h - p.nozzle_length
    rigid = [
        ("cylinder", (r, (h - hb) / 2), (0, 0, -(h + hb) / 2)),
        ("cylinder", (r, (sh_top - hb) / 2), (0, 0, (sh_top + hb) / 2)),
        ("cylinder", (p.nozzle_radius, p.nozzle_length / 2), (0, 0, h - p.nozzle_length / 2)),
        ("cylinder", (r_core, hb), (0, 0, 0)),
    ]
    vols = [math.pi * s[0] ** 2 * 2 * s[1] for _, s, _ in rigid]
    m_rigid = spec.mass - wall_total
    lines = [f'{indent}<body name="{name}" pos="{_v(pos)}" quat="{_v(quat_wxyz)}">']
    if free:
        lines.append(f'{indent}  <freejoint name="{name}_free"/>')
    for i, ((gt, size, gpos), vol) in enumerate(zip(rigid, vols)):
        lines.append(f'{indent}  <geom name="{name}_g{i}" type="{gt}" size="{_v(size)}" pos="{_v(gpos)}" '
                     f'mass="{m_rigid * vol / sum(vols):.8g}" rgba="{rgba}" {fr} group="{group}"/>')
    lines.append(f'{indent}  <site name="{name}_opening" pos="0 0 {h:.8g}" size="0.003"/>')
    half_w = 0.97 * r * math.tan(math.pi / p.n_walls)
    rw = r - p.wall_thickness / 2
    for k in range(p.n_walls):
        a = 2 * math.pi * k / p.n_walls
        q = (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))
        lines += [
            f'{indent}  <body name="{name}_wall{k}" pos="{_v((rw * math.cos(a), rw * math.sin(a), 0.0))}" quat="{_v(q)}">',
            f'{indent}    <joint name="{name}_wall{k}" type="slide" axis="-1 0 0" range="0 {p.travel:.8g}" limited="true" '
            f'stiffness="{p.stiffness:.8g}" springref="0" damping="{p.damping:.8g}"/>',
            f'{indent}    <geom name="{name}_wall{k}" type="box" size="{_v((p.wall_thickness / 2, half_w, hb))}" '
            f'mass="{p.wall_mass:.8g}" rgba="{rgba}" {fr} solref="{_v(p.solref)}" priority="1" contype="1" conaffinity="2" '
            f'group="{group}"/>',
            f"{indent}  </body>",
        ]
    lines.append(f"{indent}</body>")
    return "\n".join(lines)


@dataclass(frozen=True)
class PourParams:
    """Flow model of `PourModel`.

    volume_factor : eta, the fraction of plate area x displacement that is displaced volume.
    flow_gain : 1/s, nozzle flow per ml of squeeze beyond the yield volume.
    yield_ml : ml of squeeze below which ketchup (a yield-stress fluid) does not flow.
    density : g/ml of ketchup.
    min_down : c0, cosine threshold: ketchup leaves only when ``-z_bottle . z_world > c0``
        (0.26: the opening at least 15 degrees below horizontal); full flow when inverted.
    content_g : ketchup in the bottle (g); pouring stops when it is used up.
    orifice_radius : m, radius of the nozzle's opening: the stream leaves at ``v0 = Q / (pi r^2)``.
    segment_m : m, the longest straight piece of the ballistic path cast against the world.
    max_flight_s : s, flight time after which a stream that hit nothing counts as lost.
    """

    volume_factor: float = 0.6
    flow_gain: float = 0.6
    yield_ml: float = 1.0
    density: float = 1.1
    min_down: float = 0.26
    content_g: float = 60.0
    orifice_radius: float = 0.002
    segment_m: float = 0.005
    max_flight_s: float = 1.0


@dataclass(frozen=True)
class LandingDisc:
    """A horizontal disc that catches ketchup: ``centre`` (3,) in the world (m), ``radius`` (m);
    a landing point counts when its xy distance to the centre is <= radius and it lies within
    ``height_tol`` (m) of the centre's height."""

    centre: tuple[float, float, float]
    radius: float
    height_tol: float = 0.03


class PourModel:
    """Ketchup flow from the bottle built by `ketchup_body_xml` (module docstring).

    Parameters
    ----------
    model : mujoco.MjModel
    bottle : the bottle's body name (walls ``<bottle>_wall<k>``, site ``<bottle>_opening``).
    params : PourParams

    Attributes
    ----------
    poured_g : float  ketchup poured so far (g).
    flow_g_s : float  ketchup flow in the last update (g/s).
    squeeze_ml : float  squeeze volume at the last update (ml).
    lost_g : float  ketchup whose stream hit nothing within ``max_flight_s`` (g).
    last_landing : (3,) world point where the last poured ketchup landed (NaN before any).

    Where it lands
    --------------
    Every update that pours, the stream leaves the ``<bottle>_opening`` site along the bottle's
    ``+z`` axis (the nozzle) at ``v0 = Q / (pi r_orifice^2)`` (``Q`` the volume flow) and flies
    ballistically, ``p(t) = p0 + v0 d t + g t^2 / 2``; the parabola, cut into straight pieces of
    at most ``segment_m``, is cast against the world's geoms (``mj_ray``, every geom group, the
    bottle's own rigid body excluded) and the grams of that update are booked on the first geom
    it meets, at the point it meets it. Flight time is not simulated: ketchup lands the step it
    leaves (a 0.2 s flight moves the bottle by millimetres). `landed_g` sums what landed on a
    body (and its children) or inside a `LandingDisc`.
    """

    def __init__(self, model: Any, bottle: str = "ketchup", params: PourParams = PourParams()) -> None:
        import mujoco

        self.params = params
        self.body = body_id(model, bottle)
        qadr, areas = [], []
        k = 0
        while True:
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{bottle}_wall{k}")
            if j < 0:
                break
            g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{bottle}_wall{k}")
            qadr.append(int(model.jnt_qposadr[j]))
            size = model.geom_size[g]
            areas.append(4.0 * size[1] * size[2])
            k += 1
        if not qadr:
            raise KsError(f"body {bottle!r} has no compliant walls (build it with ketchup_body_xml)")
        self.wall_qpos = np.array(qadr, dtype=int)
        self.wall_area = np.array(areas)
        self.opening_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{bottle}_opening")
        if self.opening_site < 0:
            raise KsError(f"body {bottle!r} has no site {bottle}_opening (build it with ketchup_body_xml)")
        self.model = model
        self.reset()

    def reset(self) -> None:
        self.poured_g = 0.0
        self.flow_g_s = 0.0
        self.squeeze_ml = 0.0
        self.lost_g = 0.0
        self.last_landing = np.full(3, np.nan)
        self._geom: list[int] = []
        self._points: list[np.ndarray] = []
        self._grams: list[float] = []

    def wall_displacement(self, data: Any) -> np.ndarray:
        """Inward displacement of each wall plate (n_walls,) (m)."""
        return np.clip(data.qpos[self.wall_qpos], 0.0, None)

    def squeeze_volume(self, data: Any) -> float:
        """Squeezed volume (ml) = eta * sum(area * displacement)."""
        return float(self.params.volume_factor * np.dot(self.wall_area, self.wall_displacement(data)) * 1e6)

    def downwardness(self, data: Any) -> float:
        """``c = -z_bottle . z_world``: 1 inverted, 0 horizontal, -1 upright."""
        return float(-data.xmat[self.body].reshape(3, 3)[2, 2])

    def pour_fraction(self, data: Any) -> float:
        """``s`` in [0, 1]: the fraction of the outflow that is ketchup."""
        c0 = self.params.min_down
        return float(np.clip((self.downwardness(data) - c0) / (1.0 - c0), 0.0, 1.0))

    def flow_rate(self, data: Any) -> float:
        """Ketchup flow now (g/s): ``density * s * flow_gain * max(0, dV - yield_ml)``."""
        p = self.params
        if self.poured_g >= p.content_g:
            return 0.0
        return p.density * self.pour_fraction(data) * p.flow_gain * max(0.0, self.squeeze_volume(data) - p.yield_ml)

    def update(self, model: Any, data: Any, dt: float | None = None) -> float:
        """Advance the flow by ``dt`` (default the model's timestep); returns the flow (g/s)."""
        dt = float(model.opt.timestep) if dt is None else float(dt)
        self.squeeze_ml = self.squeeze_volume(data)
        rate = self.flow_rate(data)
        grams = min(max(0.0, self.params.content_g - self.poured_g), rate * dt)
        self.poured_g += grams
        self.flow_g_s = grams / dt if dt > 0 else 0.0
        if grams > 0:
            geom, point = self.landing(model, data, self.flow_g_s)
            self.last_landing = point
            if geom < 0:
                self.lost_g += grams
            else:
                self._geom.append(geom)
                self._points.append(point)
                self._grams.append(grams)
        return self.flow_g_s

    def exit_speed(self, flow_g_s: float) -> float:
        """Speed (m/s) of the stream leaving the orifice at a flow of ``flow_g_s`` (g/s)."""
        p = self.params
        q = flow_g_s / p.density * 1e-6                     # m^3/s
        return q / (math.pi * p.orifice_radius ** 2)

    def landing(self, model: Any, data: Any, flow_g_s: float) -> tuple[int, np.ndarray]:
        """Where a stream of ``flow_g_s`` (g/s) leaving the nozzle now lands: ``(geom id, point
        (3,))``, ``(-1, NaN)`` when it meets nothing within ``max_flight_s`` (class doc)."""
        import mujoco

        p = self.params
        p0 = data.site_xpos[self.opening_site].copy()
        d = data.xmat[self.body].reshape(3, 3)[:, 2].copy()
        v0 = self.exit_speed(flow_g_s) * d
        g = np.asarray(model.opt.gravity, dtype=float)
        gid = np.zeros(1, dtype=np.int32)
        t, a = 0.0, p0 + 1e-4 * d   # start just outside the orifice
        while t < p.max_flight_s:
            speed = float(np.linalg.norm(v0 + g * t))
            dt = min(p.segment_m / max(speed, 1e-6), p.max_flight_s - t)
            t1 = t + dt
            b = p0 + v0 * t1 + 0.5 * g * t1 ** 2
            x = mujoco.mj_ray(model, data, a, b - a, None, 1, self.body, gid)
            if 0.0 <= x <= 1.0 and gid[0] >= 0:
                return int(gid[0]), a + x * (b - a)
            a, t = b, t1
        return -1, np.full(3, np.nan)

    def landed_g(self, target: str | int | LandingDisc) -> float:
        """Grams that landed on ``target``: a body (name or id; its child bodies count too) or a
        `LandingDisc`."""
        if not self._grams:
            return 0.0
        grams = np.asarray(self._grams)
        if isinstance(target, LandingDisc):
            pts = np.asarray(self._points)
            c = np.asarray(target.centre, dtype=float)
            inside = (np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]) <= target.radius) & \
                     (np.abs(pts[:, 2] - c[2]) <= target.height_tol)
            return float(grams[inside].sum())
        on = np.isin(np.asarray(self._geom), subtree_geoms(self.model, target))
        return float(grams[on].sum())

    def landing_log(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every booked landing: geom ids (n,), points (n, 3) (m) and grams (n,)."""
        if not self._grams:
            return np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros(0)
        return np.asarray(self._geom, dtype=int), np.asarray(self._points), np.asarray(self._grams)
