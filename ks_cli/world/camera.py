"""The camera model (numpy only): pinhole intrinsics, a RealSense-like depth noise model, poses,
back-projection. `ks_cli.sim.camera.DepthCamera` renders with it by ray casting
(``mujoco.mj_multiRay``); perception reads real depth images with the same intrinsics.

The simulated camera:

One ray per pixel leaves the optical centre; the first geom it hits (in the camera's geom
groups) gives the range, turned into a z-depth and then corrupted by a RealSense-like noise
model (`DepthNoise`): Gaussian depth noise whose standard deviation grows with the square of
the depth (stereo disparity error), quantisation to the depth unit, dropout where the surface
is seen at a grazing angle, near depth discontinuities (edges), and at random.

Frames: the camera pose is a 4 x 4 camera-to-world transform of the *optical* frame
(x right, y down, z forward), the convention of ROS ``*_optical_frame`` and of the real clouds.
The world frame is the robot base frame (see `ks_cli.sim.tabletop`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels). Default: a RealSense D435 depth stream at 640 x 480."""

    fx: float = 385.0
    fy: float = 385.0
    cx: float = 319.5
    cy: float = 239.5
    width: int = 640
    height: int = 480

    def scaled(self, factor: float) -> Intrinsics:
        """The same field of view at ``factor`` times the resolution."""
        return Intrinsics(self.fx * factor, self.fy * factor, (self.cx + 0.5) * factor - 0.5,
                          (self.cy + 0.5) * factor - 0.5, int(round(self.width * factor)),
                          int(round(self.height * factor)))

    def to_dict(self) -> dict[str, float]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width,
                "height": self.height}


@dataclass(frozen=True)
class DepthNoise:
    """RealSense-like depth noise.

    Attributes
    ----------
    sigma0 : m, depth noise floor.
    sigma_z2 : 1/m, growth with depth: ``sigma(z) = sigma0 + sigma_z2 * z**2`` (about 1.2 mm at
        0.7 m, 6 mm at 2 m, as a D435 at 640 x 480).
    quantisation : m, depth unit (0 = none).
    max_incidence_deg : surfaces seen more obliquely than this (angle between the ray and the
        surface normal) return nothing.
    edge_jump : m per m of depth: a pixel whose 4-neighbour depth differs by more than
        ``edge_jump * z`` is an edge pixel, dropped with probability ``edge_dropout``.
    random_dropout : probability that any pixel returns nothing.
    min_range, max_range : m, the sensor's working range along the optical axis.
    """

    sigma0: float = 0.0005
    sigma_z2: float = 0.0015
    quantisation: float = 0.001
    max_incidence_deg: float = 80.0
    edge_jump: float = 0.04
    edge_dropout: float = 0.5
    random_dropout: float = 0.002
    min_range: float = 0.17
    max_range: float = 6.0

    @classmethod
    def none(cls) -> DepthNoise:
        """A perfect sensor (no noise, no dropout, no quantisation)."""
        return cls(0.0, 0.0, 0.0, 90.0, 1e9, 0.0, 0.0, 0.0, 1e9)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world 4 x 4 pose of an optical frame at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def pixel_rays(intr: Intrinsics, rows: np.ndarray | None = None, cols: np.ndarray | None = None) -> np.ndarray:
    """Unnormalised ray directions (H*W, 3) ``((u - cx) / fx, (v - cy) / fy, 1)`` in row-major order
    (``rows`` / ``cols``: only those pixel rows and columns, (len(rows) * len(cols), 3))."""
    r = np.arange(intr.height) if rows is None else rows
    c = np.arange(intr.width) if cols is None else cols
    v, u = np.meshgrid(np.asarray(r, dtype=float), np.asarray(c, dtype=float), indexing="ij")
    return np.stack([(u.ravel() - intr.cx) / intr.fx, (v.ravel() - intr.cy) / intr.fy,
                     np.ones(u.size)], axis=1)


def depth_to_points(depth: np.ndarray, intr: Intrinsics, pose_world: np.ndarray | None = None) -> np.ndarray:
    """Back-project a depth image (H, W) in metres to points (N, 3) (zero / non-finite depth skipped).

    Points are in the optical frame, or in the world if ``pose_world`` (4 x 4) is given.
    """
    d = np.asarray(depth, dtype=float).ravel()
    ok = np.isfinite(d) & (d > 0)
    pts = pixel_rays(intr)[ok] * d[ok, None]
    if pose_world is not None:
        pts = pts @ pose_world[:3, :3].T + pose_world[:3, 3]
    return pts


def next_frame(organised: np.ndarray, noise: DepthNoise, rng: np.random.Generator) -> np.ndarray:
    """A stream's next frame of a recorded organised cloud (H, W, 3) in the sensor frame (the
    optical axis z, rays from the origin): each pixel's depth ``z`` moves along its ray by fresh
    noise ``N(0, sigma0 + sigma_z2 z^2)`` and is quantised to ``noise.quantisation`` when that is
    set; a fraction ``noise.random_dropout`` of the pixels returns nothing (NaN). What a static
    camera looking at a static scene delivers frame after frame, to measure and test camera-rate
    (``previous=``) perception on single recorded frames. (The recorded frame carries its own
    sensor noise already, so the next frame is noisier than a real one.)"""
    org = np.asarray(organised, dtype=float)
    if org.ndim != 3 or org.shape[2] != 3:
        raise ValueError(f"expected an organised (H, W, 3) cloud, got shape {org.shape}")
    z = org[..., 2]
    ok = np.isfinite(z) & (z > 0)
    zs = np.where(ok, z, 1.0)
    z_new = zs + (noise.sigma0 + noise.sigma_z2 * zs * zs) * rng.standard_normal(z.shape)
    if noise.quantisation > 0:
        z_new = np.round(z_new / noise.quantisation) * noise.quantisation
    out = org * (z_new / zs)[..., None]
    drop = ~ok | (z_new <= 0)
    if noise.random_dropout > 0:
        drop |= rng.random(z.shape) < noise.random_dropout
    out[drop] = np.nan
    return out
