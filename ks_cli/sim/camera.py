"""A depth camera made by ray casting (``mujoco.mj_multiRay``; no OpenGL, runs headless).

The camera model (intrinsics, noise, frames) is `ks_cli.world.camera`.

What the rays see: objects and the table live in MuJoCo geom groups 0-2, the arm in group 3 and
the hand in group 4 (`ks_cli.sim.robot`). By default the camera sees everything (`SEE_ALL`):
in a task world the arm and hand occlude the scene and appear in the cloud, as on a real robot.
`SCENE_ONLY` excludes the robot, for labelled dataset generation (`ks_cli.sim.scene_render`).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from ks_cli.world.camera import DepthNoise, Intrinsics, depth_to_points, look_at, pixel_rays  # noqa: F401  (re-exported)

#: Geom groups seen by a camera that sees the robot too (task worlds; the default).
SEE_ALL: tuple[int, ...] = (1, 1, 1, 1, 1, 1)
#: Geom groups of the scene without the robot (objects and table: dataset generation).
SCENE_ONLY: tuple[int, ...] = (1, 1, 1, 0, 0, 0)


def _rt(R: np.ndarray) -> np.ndarray:
    """``R.T`` as a contiguous array: a (N, 3) x (3, 3) product of the image's rays with the
    transposed view of the pose's rotation block takes numpy's unblocked loop (~23 ms for 640 x 480
    rays); with a contiguous copy it goes to BLAS (~1.5 ms) with the same numbers (the same three
    products and two sums per element; checked on every task frame by the episode hashes)."""
    return np.ascontiguousarray(np.asarray(R, dtype=float).T)


def _ray_grid(intr: Intrinsics, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The camera-frame rays (n, 3) of the pixels ``rows x cols`` (row-major; `pixel_rays`' entries
    of those pixels), their unit rays (n, 3) and their axis cosines (n,)."""
    rays = pixel_rays(intr, rows, cols)
    norm = np.linalg.norm(rays, axis=1)
    return rays, rays / norm[:, None], 1.0 / norm   # the cosine: the z-component of each unit ray


@dataclass(frozen=True)
class _RayGrid:
    """The pixels a render at one stride casts, a function of the intrinsics and the stride only: an
    (h, w) grid of every ``stride``-th row and column, its unit rays, the rays' axis cosines and
    camera-frame rays. Read-only arrays, made once per process (`_ray_grid_of`) and shared by
    every camera with those intrinsics: an episode builds a new camera, and the grid of 76,800 rays
    cost ~4 ms an episode to make."""

    h: int
    w: int
    unit: np.ndarray
    cos: np.ndarray
    rays: np.ndarray


@lru_cache(maxsize=16)
def _ray_grid_of(intr: Intrinsics, stride: int) -> _RayGrid:
    H, W = intr.height, intr.width
    rows, cols = np.arange(0, H, stride), np.arange(0, W, stride)
    rays, unit, cos = _ray_grid(intr, rows, cols)   # only the pixels cast
    for a in (unit, cos, rays):
        a.setflags(write=False)
    return _RayGrid(rows.size, cols.size, unit, cos, rays)


@dataclass
class _RaySet:
    """The pixels one `DepthCamera.render` casts (`_RayGrid`) and this camera's ``mj_multiRay``
    result buffers (geom id, distance, normal)."""

    grid: _RayGrid
    geomid: np.ndarray
    dist: np.ndarray
    normal: np.ndarray

    @property
    def h(self) -> int:
        return self.grid.h

    @property
    def w(self) -> int:
        return self.grid.w


@njit(cache=True)
def _depth_image(dist: np.ndarray, geomid: np.ndarray, cos: np.ndarray, cos_inc: np.ndarray, cos_inc_min: float,
                 min_range: float, max_range: float, edge_jump: float, edge_u: np.ndarray, edge_dropout: float,
                 drop_u: np.ndarray, random_dropout: float, sigma0: float, sigma_z2: float, normal: np.ndarray,
                 quantisation: float, h: int, w: int, z_out: np.ndarray, gid_out: np.ndarray) -> None:
    """The depth image (h x w pixels, row-major) of the rays' hits into ``z_out`` (m, 0: no return) and
    ``gid_out`` (-1: none), `DepthNoise`'s steps in order: the depth along the optical axis
    (``dist cos``) of the rays that hit; the working range; the incidence (``cos_inc`` >=
    ``cos_inc_min``, when given); the edge pixels (a 4-neighbour depth jump above ``edge_jump z``)
    dropped where ``edge_u < edge_dropout``; the random dropout (``drop_u < random_dropout``); the
    depth noise ``(sigma0 + sigma_z2 z^2) normal``; the quantisation. An empty draw skips its step;
    the draws are the generator's, in this order, one per pixel."""
    n = h * w
    z = np.empty(n)
    valid = np.empty(n, dtype=np.bool_)
    for i in range(n):
        hit = geomid[i] >= 0 and dist[i] >= 0
        z[i] = dist[i] * cos[i] if hit else 0.0
        gid_out[i] = geomid[i] if hit else -1
        valid[i] = z[i] > 0 and z[i] >= min_range and z[i] <= max_range
        if cos_inc.shape[0]:
            valid[i] = valid[i] and cos_inc[i] >= cos_inc_min
    if edge_u.shape[0]:
        img = np.empty(n)
        thr = np.empty(n)
        for i in range(n):
            img[i] = z[i] if valid[i] else 0.0
            thr[i] = edge_jump * max(img[i], 1e-6)
        jump = np.zeros(n, dtype=np.bool_)
        for r in range(h):
            for c in range(w):
                i = r * w + c
                if c + 1 < w and abs(img[i + 1] - img[i]) > min(thr[i + 1], thr[i]):
                    jump[i] = True
                    jump[i + 1] = True
                if r + 1 < h and abs(img[i + w] - img[i]) > min(thr[i + w], thr[i]):
                    jump[i] = True
                    jump[i + w] = True
        for i in range(n):
            if jump[i] and edge_u[i] < edge_dropout:
                valid[i] = False
    for i in range(n):
        if drop_u.shape[0] and not drop_u[i] >= random_dropout:
            valid[i] = False
        zi = z[i]
        if normal.shape[0]:
            zi = zi + (sigma0 + sigma_z2 * (zi * zi)) * normal[i]
        if quantisation > 0:
            zi = np.rint(zi / quantisation) * quantisation
        z_out[i] = zi if valid[i] and zi > 0 else 0.0
        if not z_out[i] > 0:
            gid_out[i] = -1


class DepthCamera:
    """Ray-cast depth camera.

    Parameters
    ----------
    model : mujoco.MjModel.
    intrinsics : `Intrinsics`.
    pose_world : (4, 4) camera-to-world pose of the optical frame (`look_at`).
    noise : `DepthNoise` (``DepthNoise.none()`` for perfect depth).
    seed : seed of the noise generator (each render draws fresh noise from it).
    geomgroup : which of MuJoCo's 6 geom groups the rays see. Default `SEE_ALL`: the table, the
        objects and the robot (arm group 3, hand group 4), so the robot occludes the scene and its
        own points appear in the cloud; `SCENE_ONLY` leaves the robot out.
    threads : how many threads cast the rays (default 2). The image's rows are split into that
        many contiguous blocks, each cast by its own ``mj_multiRay`` call; the bindings release
        the GIL in it, so the blocks run in parallel. Every ray is independent of the others, so
        the image is the same for any thread count (tested): wall time only, the CPU time is the
        same.
    """

    def __init__(self, model, intrinsics: Intrinsics = Intrinsics(), pose_world: np.ndarray | None = None,
                 noise: DepthNoise = DepthNoise(), seed: int = 0,
                 geomgroup: tuple[int, ...] = SEE_ALL, *, threads: int = 2) -> None:
        if int(threads) < 1:
            raise ValueError(f"DepthCamera threads must be >= 1, got {threads}")
        self.model = model
        self.intrinsics = intrinsics
        self.pose_world = np.eye(4) if pose_world is None else np.asarray(pose_world, dtype=float)
        self.noise = noise
        self.seed = seed
        self.geomgroup = np.asarray(geomgroup, dtype=np.uint8)
        self._rng = np.random.default_rng(seed)
        # the rays' longest reach along the optical axis: 1 / the smallest axis cosine of the image, a
        # corner's (the cosine falls monotonically away from the principal point, in floats too)
        H, W = intrinsics.height, intrinsics.width
        self._cos_min = float(_ray_grid(intrinsics, np.array([0, H - 1]), np.array([0, W - 1]))[2].min())
        self._raysets: dict[int, _RaySet] = {}
        self.threads = int(threads)
        self._copies: list = []   # MjData copies, one per extra thread (`_cast`)

    def set_pose(self, pose_world: np.ndarray) -> None:
        self.pose_world = np.asarray(pose_world, dtype=float)

    def _rays(self, stride: int) -> _RaySet:
        """The pixels cast at ``stride`` (every ``stride``-th row and column; 1 = all) with their
        rays and result buffers, made once per stride."""
        stride = int(stride)
        if stride < 1:
            raise ValueError(f"DepthCamera stride must be >= 1, got {stride}")
        rs = self._raysets.get(stride)
        if rs is None:
            g = _ray_grid_of(self.intrinsics, stride)
            n = g.h * g.w
            rs = _RaySet(g, np.zeros(n, dtype=np.int32), np.zeros(n), np.zeros(3 * n))
            self._raysets[stride] = rs
        return rs

    def render(self, data, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Depth (H, W) in metres (0 = no return) and the id of the geom each pixel saw (-1 none).

        ``data`` must be forward-computed (``mujoco.mj_forward``) for its geom poses. With
        ``stride`` > 1 only every ``stride``-th pixel along both image axes is cast (the pixels
        an image-space decimation keeps): the result is that (ceil(H / s), ceil(W / s)) grid, and
        the edge-dropout test compares each cast pixel with its cast neighbours (``stride`` px away).
        """
        rs = self._rays(stride)
        R, t = self.pose_world[:3, :3], self.pose_world[:3, 3]
        vec = np.ascontiguousarray((rs.grid.unit @ _rt(R)).ravel())
        cutoff = self.noise.max_range / self._cos_min
        self._cast(data, np.ascontiguousarray(t, dtype=float), vec, cutoff, rs)
        z, gid = self._corrupt(vec.reshape(-1, 3), rs)
        return z.reshape(rs.h, rs.w), gid.reshape(rs.h, rs.w)

    def _cast(self, data, origin: np.ndarray, vec: np.ndarray, cutoff: float, rs: _RaySet | None = None) -> None:
        """``mj_multiRay`` of every pixel's ray from ``origin`` into the geom id, distance and
        normal buffers; with ``threads > 1`` the rows in contiguous blocks, in parallel (the
        bindings release the GIL; each call writes its own slice of the buffers). ``mj_multiRay``
        takes its scratch memory from the data's stack, so every block but the first casts on its
        own exact copy of ``data`` (``mj_copyData``, ~0.2 ms): no two threads share an ``mjData``."""
        import mujoco

        rs = self._rays(1) if rs is None else rs
        n = rs.dist.size
        gid, dist, nrm = rs.geomid, rs.dist, rs.normal

        def cast(d, a: int, b: int) -> None:
            mujoco.mj_multiRay(self.model, d, origin, vec[3 * a:3 * b], self.geomgroup, 1, -1, gid[a:b],
                               dist[a:b], nrm[3 * a:3 * b], b - a, cutoff)

        k = min(self.threads, rs.h)
        if k == 1:
            cast(data, 0, n)
            return
        while len(self._copies) < k - 1:
            self._copies.append(mujoco.MjData(self.model))
        datas = [data]
        for c in self._copies[:k - 1]:
            mujoco.mj_copyData(c, self.model, data)
            datas.append(c)
        cuts = [(rs.h * j // k) * rs.w for j in range(k + 1)]
        with ThreadPoolExecutor(max_workers=k - 1) as pool:   # the calling thread casts the first block
            futures = [pool.submit(cast, d, a, b) for d, a, b in zip(datas[1:], cuts[1:-1], cuts[2:])]
            cast(datas[0], cuts[0], cuts[1])
            for f in futures:
                f.result()

    def _corrupt(self, dirs: np.ndarray, rs: _RaySet) -> tuple[np.ndarray, np.ndarray]:
        """The sensor's depth (n,) and geom ids (n,) of the cast rays' results in ``rs`` (`DepthNoise`;
        ``dirs`` (n, 3) the rays' world directions): the generator's draws, then one compiled pass
        (`_depth_image`)."""
        nz, rng = self.noise, self._rng
        n = rs.dist.size
        none = np.zeros(0)
        cos_inc = none
        if nz.max_incidence_deg < 90.0:   # numpy's einsum: its SIMD loop rounds as a compiled dot does not
            cos_inc = np.abs(np.einsum("ij,ij->i", rs.normal.reshape(-1, 3), dirs))
        edges = nz.edge_dropout > 0 and nz.edge_jump < 1e8
        edge_u = rng.random(n) if edges else none
        drop_u = rng.random(n) if nz.random_dropout > 0 else none
        normal = rng.standard_normal(n) if nz.sigma0 > 0 or nz.sigma_z2 > 0 else none
        z, gid = np.empty(n), np.empty(n, dtype=np.int64)
        _depth_image(rs.dist, rs.geomid, rs.grid.cos, cos_inc, float(np.cos(np.radians(nz.max_incidence_deg))),
                     float(nz.min_range), float(nz.max_range), float(nz.edge_jump), edge_u, float(nz.edge_dropout),
                     drop_u, float(nz.random_dropout), float(nz.sigma0), float(nz.sigma_z2), normal,
                     float(nz.quantisation), rs.h, rs.w, z, gid)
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
            `ks_cli.sim.tabletop.geom_object_ids`).
        """
        depth, gid = self.render(data)
        d = depth.ravel()
        ok = d > 0
        pts = self._rays(1).grid.rays[ok] * d[ok, None]
        R, t = self.pose_world[:3, :3], self.pose_world[:3, 3]
        return pts @ _rt(R) + t, gid.ravel()[ok]

    def capture_organised(self, data, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """The organised cloud of a capture: (H, W, 3) float64 in the world (= robot base) frame,
        NaN where the sensor returns nothing, and the geom id of each pixel (H, W) (-1 none).

        This is what `ks_cli.perception.pipeline.perceive` takes for its organised fast path
        (image-space stride before the voxel grid; instance masks per pixel). With ``stride`` > 1
        only the pixels an image-space decimation by ``stride`` keeps are cast (`render`); the
        others are NaN (-1), so `perceive` with the same stride reads the same pixels, at a
        ``stride**2``-th of the rays. `organised_points` gives the cast pixels alone.
        """
        pts, gid = self._organised(data, stride)
        if stride == 1:
            return pts, gid
        H, W = self.intrinsics.height, self.intrinsics.width
        full = np.full((H, W, 3), np.nan)
        full[::stride, ::stride] = pts
        g = np.full((H, W), -1, dtype=np.int64)
        g[::stride, ::stride] = gid
        return full, g

    def organised_points(self, data, stride: int = 1) -> np.ndarray:
        """The cast pixels of a capture at ``stride``: the grid of every ``stride``-th pixel per image
        axis, (ceil(H / stride), ceil(W / stride), 3) float64 in the world frame, NaN where the sensor
        returns nothing. `perceive` reads it with ``decimated=True`` and the same stride: the result
        is that of `capture_organised`'s full image, without making the image (a task's frame)."""
        return self._organised(data, stride)[0]

    def _organised(self, data, stride: int) -> tuple[np.ndarray, np.ndarray]:
        """The cast pixels' points (h, w, 3) (world frame, NaN holes) and geom ids (h, w) of a render at ``stride``."""
        depth, gid = self.render(data, stride)
        rs = self._rays(stride)
        d = depth.ravel()
        pts = rs.grid.rays * d[:, None]
        R, t = self.pose_world[:3, :3], self.pose_world[:3, 3]
        pts = pts @ _rt(R) + t
        pts[d <= 0] = np.nan
        return pts.reshape(rs.h, rs.w, 3), gid
