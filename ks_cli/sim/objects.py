"""MJCF bodies of the catalogue's objects (`ks_cli.world.catalogue`).

The body's origin is the centre of the object's axis-aligned bounding box in its rest pose, so the
body position is the ground-truth centroid that perception estimates.
"""

from __future__ import annotations

import math

from ks_cli.world.catalogue import CATALOGUE, ObjectSpec, tray_chamber_centres  # noqa: F401  (re-exported)

# ----------------------------------------------------------------------------- MJCF

#: m: how far a bowl's base disc reaches below the bowl's bottom (module `_geoms`).
BASE_SKIRT = 0.02


def _f(v: float) -> str:
    return f"{v:.6g}"


def _vec(v) -> str:
    return " ".join(_f(float(x)) for x in v)


def _geoms(spec: ObjectSpec, fixed: bool = False) -> list[tuple[str, dict[str, str], float]]:
    """(type, attributes, volume) of each geom of the object, in the body frame (``fixed``: the body
    is welded to the world, where a bowl's base may reach into the table)."""
    s = spec.size
    out: list[tuple[str, dict[str, str], float]] = []
    if spec.shape == "ellipsoid":
        out.append(("ellipsoid", {"size": _vec(s[:3])}, 4 / 3 * math.pi * s[0] * s[1] * s[2]))
    elif spec.shape == "sphere":
        out.append(("sphere", {"size": _f(s[0])}, 4 / 3 * math.pi * s[0] ** 3))
    elif spec.shape == "cylinder":
        out.append(("cylinder", {"size": _vec(s[:2])}, math.pi * s[0] ** 2 * 2 * s[1]))
    elif spec.shape == "box":
        out.append(("box", {"size": _vec(s[:3])}, 8 * s[0] * s[1] * s[2]))
    elif spec.shape == "bowl":
        radius, height, wall, base_r = s
        # a fixed bowl's base disc continues BASE_SKIRT below the bowl's bottom (into the table:
        # hidden, and two fixed bodies do not collide): a 5 mm plate lets a dropped 5 g grape sink
        # through it under MuJoCo's soft contacts and stay trapped between plate and table with
        # ~2.3 N on it (docs/reproducibility.md); the volume (mass) is the plate's own. A free bowl
        # (a scene's clutter) keeps the plate: it stands on it
        thick = wall + (BASE_SKIRT if fixed else 0.0)
        out.append(("cylinder", {"size": _vec((base_r, thick / 2)), "pos": _vec((0, 0, -height / 2 + wall - thick / 2))},
                    math.pi * base_r ** 2 * wall))
        n = 16
        flare = math.atan2(radius - base_r, height)
        slant = math.hypot(radius - base_r, height)
        r_mid = (radius + base_r) / 2.0 - wall / 2.0
        half_w = math.pi * (radius + base_r) / 2.0 / n * 1.08
        for k in range(n):
            a = 2 * math.pi * k / n
            # rotate about z by a, then tilt outward about the local y (tangent) axis by the flare
            qz = (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))
            qy = (math.cos(flare / 2), 0.0, math.sin(flare / 2), 0.0)
            q = _qmul(qz, qy)
            out.append(("box", {"size": _vec((wall / 2, half_w, slant / 2)),
                                "pos": _vec((r_mid * math.cos(a), r_mid * math.sin(a), 0.0)),
                                "quat": _vec(q)}, wall * 2 * half_w * slant))
    elif spec.shape == "tray":
        rows, cols, pitch, height, wall, base = s
        rows, cols = int(rows), int(cols)
        hx, hy, hz = spec.half_extents
        out.append(("box", {"size": _vec((hx, hy, base / 2)), "pos": _vec((0, 0, -hz + base / 2))}, 8 * hx * hy * base / 2))
        wall_h = (height - base) / 2
        zc = -hz + base + wall_h
        for i in range(rows + 1):
            y = (i - rows / 2.0) * pitch
            out.append(("box", {"size": _vec((hx, wall / 2, wall_h)), "pos": _vec((0, y, zc))}, 8 * hx * wall / 2 * wall_h))
        for j in range(cols + 1):
            x = (j - cols / 2.0) * pitch
            out.append(("box", {"size": _vec((wall / 2, hy, wall_h)), "pos": _vec((x, 0, zc))}, 8 * hy * wall / 2 * wall_h))
    else:
        raise ValueError(f"unknown shape {spec.shape!r}")
    return out


def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def contact_attrs(spec: ObjectSpec, rolling_friction: float | None = None) -> str:
    """The MJCF ``friction`` and ``condim`` attributes of an object's geoms: the spec's sliding and
    torsional friction and a small rolling friction (``condim=4``), or ``rolling_friction`` (m) with
    ``condim=6`` (MuJoCo's rolling friction needs it)."""
    roll, condim = (0.0001, 4) if rolling_friction is None else (float(rolling_friction), 6)
    return f'friction="{float(spec.friction):.4g} {spec.torsional_friction:g} {roll:g}" condim="{condim}"'


def object_body_xml(name: str, spec: ObjectSpec, pos, quat_wxyz, *, free: bool = True, group: int = 0,
                    indent: str = "    ", rolling_friction: float | None = None) -> str:
    """The MJCF ``<body>`` of an object.

    The body is named ``name``; its geoms ``name_g0``, ``name_g1``, ...; a free joint
    ``name_free`` when ``free``. The object's mass is split over its geoms by volume; each geom
    gets `contact_attrs` (the spec's friction; ``rolling_friction`` (m) sets condim 6).

    Parameters
    ----------
    pos : (3,) body origin in the world (m).
    quat_wxyz : (4,) orientation, w first (MuJoCo's convention).
    group : MJCF geom group (0 for objects; the robot is in groups 3-4, `ks_cli.sim.camera.SCENE_ONLY`
        sees groups 0-2).
    """
    geoms = _geoms(spec, fixed=not free)
    total = sum(v for _, _, v in geoms)
    lines = [f'{indent}<body name="{name}" pos="{_vec(pos)}" quat="{_vec(quat_wxyz)}">']
    if free:
        lines.append(f'{indent}  <freejoint name="{name}_free"/>')
    rgba = _vec(spec.rgba)
    contact = contact_attrs(spec, rolling_friction)
    for i, (gtype, attrs, vol) in enumerate(geoms):
        mass = spec.mass * vol / total
        extra = " ".join(f'{k}="{v}"' for k, v in attrs.items())
        lines.append(
            f'{indent}  <geom name="{name}_g{i}" type="{gtype}" {extra} mass="{mass:.6g}" rgba="{rgba}" '
            f'{contact} group="{group}"/>')
    lines.append(f"{indent}</body>")
    return "\n".join(lines)
