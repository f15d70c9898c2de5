"""A depth camera made by ray casting (``mujoco.mj_multiRay``; no OpenGL, runs headless).

One ray per pixel leaves the optical centre; the first geom it hits (in the camera's geom
groups) gives the range, turned into a z-depth and then corrupted by a RealSense-like noise
model (`DepthNoise`): Gaussian depth noise whose standard deviation grows with the square of
the depth (stereo disparity error), quantisation to the depth unit, dropout where the surface
is seen at a grazing angle, near depth discontinuities (edges), and at random.

Frames: the camera pose is a 4 x 4 camera-to-world transform of the *optical* frame
(x right, y down, z forward), the convention of ROS ``*_optical_frame`` and of the real clouds.
The world frame is the robot base frame (see `ks_cli.sim.world`).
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


def pixel_rays(intr: Intrinsics) -> np.ndarray:
    """Unnormalised ray directions (H*W, 3) ``((u - cx) / fx, (v - cy) / fy, 1)`` in row-major order."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=float), np.arange(intr.height, dtype=float))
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


class DepthCamera:
    """Ray-cast depth camera.

    Parameters
    ----------
    model : mujoco.MjModel.
    intrinsics : `Intrinsics`.
    pose_world : (4, 4) camera-to-world pose of the optical frame (`look_at`).
    noise : `DepthNoise` (``DepthNoise.none()`` for perfect depth).
    seed : seed of the noise generator (each render draws fresh noise from it).
    geomgroup : which of MuJoCo's 6 geom groups the rays see. Default: groups 0-2 (table,
        objects); the robot's geoms live in groups 3-5 so that it does not occlude the scene.
        Pass ``(1, 1, 1, 1, 1, 1)`` to see the robot too.
    """

    def __init__(self, model, intrinsics: Intrinsics = Intrinsics(), pose_world: np.ndarray | None = None,
                 noise: DepthNoise = DepthNoise(), seed: int = 0,
                 geomgroup: tuple[int, ...] = (1, 1, 1, 0, 0, 0)) -> None:
        self.model = model
        self.intrinsics = intrinsics
        self.pose_world = np.eye(4) if pose_world is None else np.asarray(pose_world, dtype=float)
        self.noise = noise
        self.seed = seed
        self.geomgroup = np.asarray(geomgroup, dtype=np.uint8)
        self._rng = np.random.default_rng(seed)
        self._rays_cam = pixel_rays(intrinsics)
        norm = np.linalg.norm(self._rays_cam, axis=1)
        self._unit_cam = self._rays_cam / norm[:, None]
        self._cos_axis = 1.0 / norm  # z-component of each unit ray
        n = intrinsics.width * intrinsics.height
        self._geomid = np.zeros(n, dtype=np.int32)
        self._dist = np.zeros(n, dtype=np.float64)
        self._normal = np.zeros(3 * n, dtype=np.float64)

    def set_pose(self, pose_world: np.ndarray) -> None:
        self.pose_world = np.asarray(pose_world, dtype=float)

    def render(self, data) -> tuple[np.ndarray, np.ndarray]:
        """Depth (H, W) in metres (0 = no return) and the id of the geom each pixel saw (-1 none).

        ``data`` must be forward-computed (``mujoco.mj_forward``) for its geom poses.
        """
        import mujoco

        intr = self.intrinsics
        H, W = intr.height, intr.width
        R, t = self.pose_world[:3, :3], self.pose_world[:3, 3]
        vec = np.ascontiguousarray((self._unit_cam @ R.T).ravel())
        cutoff = self.noise.max_range / float(self._cos_axis.min())
        mujoco.mj_multiRay(self.model, data, np.ascontiguousarray(t, dtype=float), vec, self.geomgroup, 1, -1,
                           self._geomid, self._dist, self._normal, H * W, cutoff)
        hit = (self._geomid >= 0) & (self._dist >= 0)
        z = np.where(hit, self._dist * self._cos_axis, 0.0)
        gid = np.where(hit, self._geomid, -1).astype(np.int64)
        z, gid = self._corrupt(z, gid, vec.reshape(-1, 3))
        return z.reshape(H, W), gid.reshape(H, W)

    def _corrupt(self, z: np.ndarray, gid: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nz = self.noise
        rng = self._rng
        H, W = self.intrinsics.height, self.intrinsics.width
        valid = (z > 0) & (z >= nz.min_range) & (z <= nz.max_range)
        if nz.max_incidence_deg < 90.0:
            normals = self._normal.reshape(-1, 3)
            cos_inc = np.abs(np.einsum("ij,ij->i", normals, dirs))
            valid &= cos_inc >= np.cos(np.radians(nz.max_incidence_deg))
        if nz.edge_dropout > 0 and nz.edge_jump < 1e8:
            img = np.where(valid, z, 0.0).reshape(H, W)
            jump = np.zeros((H, W), dtype=bool)
            dx = np.abs(np.diff(img, axis=1))
            dy = np.abs(np.diff(img, axis=0))
            thr = nz.edge_jump * np.maximum(img, 1e-6)
            ex = dx > np.minimum(thr[:, 1:], thr[:, :-1])
            ey = dy > np.minimum(thr[1:, :], thr[:-1, :])
            jump[:, 1:] |= ex
            jump[:, :-1] |= ex
            jump[1:, :] |= ey
            jump[:-1, :] |= ey
            drop = jump.ravel() & (rng.random(H * W) < nz.edge_dropout)
            valid &= ~drop
        if nz.random_dropout > 0:
            valid &= rng.random(H * W) >= nz.random_dropout
        sigma = nz.sigma0 + nz.sigma_z2 * z ** 2
        if nz.sigma0 > 0 or nz.sigma_z2 > 0:
            z = z + sigma * rng.standard_normal(z.shape)
        if nz.quantisation > 0:
            z = np.round(z / nz.quantisation) * nz.quantisation
        z = np.where(valid & (z > 0), z, 0.0)
        gid = np.where(z > 0, gid, -1)
        return z, gid

    def render_depth(self, data) -> np.ndarray:
        """Depth image (H, W) in metres, 0 where the sensor returns nothing."""
        return self.render(data)[0]

    def capture(self, data) -> tuple[np.ndarray, np.ndarray]:
        """A point cloud in the world (= robot base) frame.

        Returns
        -------
        points : (N, 3) float64, metres, one per pixel with a return (row-major pixel order).
        geom_ids : (N,) int64, the geom each point lies on (map to objects with
            `ks_cli.sim.world.geom_object_ids`).
        """
        depth, gid = self.render(data)
        d = depth.ravel()
        ok = d > 0
        pts = self._rays_cam[ok] * d[ok, None]
        R, t = self.pose_world[:3, :3], self.pose_world[:3, 3]
        return pts @ R.T + t, gid.ravel()[ok]
